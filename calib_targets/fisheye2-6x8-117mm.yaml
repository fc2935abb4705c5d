# Checkerboard of ../shared/data/fisheye2 (Improved OcamCalib test data): 7 x 9 squares.
name: fisheye2-6x8-117mm
kind: checkerboard
inner_corners: {rows: 6, cols: 8}
square_size_m: 0.117
margin_squares: 0.6
origin_note: "origin at the inner corner nearest the image top-left in canonical order; the 7x9 board is symmetric under a half turn"
