# A printable A3-size board: 8 x 11 squares of 60 mm.
name: checker-7x10-60mm
kind: checkerboard
inner_corners: {rows: 7, cols: 10}
square_size_m: 0.060
margin_squares: 0.6
