//! LZ4 frames (the format of AEDAT 4's LZ4 packets) decoded straight into one output buffer.
//!
//! lz4_flex's `FrameDecoder` copies every block twice (the compressed bytes into its own
//! buffer, the decompressed bytes out through `Read`); here the frame header and block list
//! of the LZ4 frame format are read in place and each block goes through lz4_flex's block
//! decoder into the caller's buffer. Checksums (header, blocks, content) and the content size
//! are verified when the frame declares them; linked blocks see the previous 64 KiB of the
//! frame's output as their dictionary.

use anyhow::{Context, Result, bail, ensure};
use twox_hash::XxHash32;

const MAGIC: u32 = 0x184D_2204;
/// Linked blocks reach back at most this far.
const WINDOW: usize = 64 * 1024;

/// Decode the LZ4 frames (one or more, concatenated; skippable frames skipped) of `src` into
/// `out` from index 0, and return the decoded length; content longer than `limit` bytes is an
/// error (a corrupt or hostile frame cannot claim unbounded memory). `out` is used as scratch
/// space: its length only grows (zero-filled as it does), and only `out[..returned]` is the
/// content.
pub fn decode_frames_into(src: &[u8], out: &mut Vec<u8>, limit: usize) -> Result<usize> {
    let (mut at, mut used) = (0usize, 0usize);
    while at < src.len() {
        let magic = read_u32(src, at).context("a truncated frame magic number")?;
        if magic & 0xFFFF_FFF0 == 0x184D_2A50 {
            let len = read_u32(src, at + 4).context("a truncated skippable frame")? as usize;
            at = (at + 8)
                .checked_add(len)
                .filter(|e| *e <= src.len())
                .context("a skippable frame runs past the packet")?;
            continue;
        }
        ensure!(magic == MAGIC, "not an LZ4 frame (magic {magic:#010x})");
        let (next, n) = decode_frame(src, at + 4, out, used, limit)?;
        at = next;
        used += n;
    }
    Ok(used)
}

/// One frame from its descriptor at `src[at..]`, appended at `out[start..]`: (the index after
/// the frame, the frame's decoded length).
fn decode_frame(
    src: &[u8],
    at: usize,
    out: &mut Vec<u8>,
    start: usize,
    limit: usize,
) -> Result<(usize, usize)> {
    let flg = *src.get(at).context("a truncated frame descriptor")?;
    let bd = *src.get(at + 1).context("a truncated frame descriptor")?;
    ensure!(flg >> 6 == 1, "LZ4 frame version {} (expected 1)", flg >> 6);
    let linked = flg & 0x20 == 0;
    let block_checksums = flg & 0x10 != 0;
    let content_size = flg & 0x08 != 0;
    let content_checksum = flg & 0x04 != 0;
    ensure!(
        flg & 0x01 == 0,
        "LZ4 frames with a dictionary id are not supported"
    );
    let max_block = match (bd >> 4) & 7 {
        4 => 64 << 10,
        5 => 256 << 10,
        6 => 1 << 20,
        7 => 4 << 20,
        b => bail!("LZ4 block size code {b} (expected 4 to 7)"),
    };
    let desc_end = at + 2 + if content_size { 8 } else { 0 };
    let desc = src
        .get(at..desc_end)
        .context("a truncated frame descriptor")?;
    let hc = *src.get(desc_end).context("a truncated frame descriptor")?;
    ensure!(
        (XxHash32::oneshot(0, desc) >> 8) as u8 == hc,
        "the LZ4 frame descriptor's checksum does not match"
    );
    let declared = content_size.then(|| u64::from_le_bytes(desc[2..10].try_into().expect("8")));
    let mut at = desc_end + 1;
    let mut pos = start;
    loop {
        let word = read_u32(src, at).context("a truncated LZ4 block header")?;
        at += 4;
        if word == 0 {
            break;
        }
        let len = (word & 0x7FFF_FFFF) as usize;
        ensure!(
            len <= max_block,
            "an LZ4 block of {len} bytes (at most {max_block})"
        );
        let block = src
            .get(at..at + len)
            .context("an LZ4 block runs past the packet")?;
        at += len;
        if block_checksums {
            check_sum(src, &mut at, block, "an LZ4 block's checksum")?;
        }
        if out.len() < pos + max_block {
            out.resize(pos + max_block, 0);
        }
        let (before, rest) = out.split_at_mut(pos);
        let n = if word & 0x8000_0000 != 0 {
            rest[..len].copy_from_slice(block);
            len
        } else if linked && pos > start {
            let dict = &before[start.max(pos.saturating_sub(WINDOW))..];
            lz4_flex::block::decompress_into_with_dict(block, &mut rest[..max_block], dict)
                .map_err(|e| anyhow::anyhow!("a corrupt LZ4 block: {e}"))?
        } else {
            lz4_flex::block::decompress_into(block, &mut rest[..max_block])
                .map_err(|e| anyhow::anyhow!("a corrupt LZ4 block: {e}"))?
        };
        pos += n;
        ensure!(pos <= limit, "LZ4 content of more than {limit} bytes");
    }
    let content = &out[start..pos];
    if let Some(size) = declared {
        ensure!(
            size == content.len() as u64,
            "an LZ4 frame of {} bytes (its header says {size})",
            content.len()
        );
    }
    if content_checksum {
        check_sum(src, &mut at, content, "the LZ4 frame's content checksum")?;
    }
    Ok((at, pos - start))
}

/// Check `data` against the xxHash32 stored at `src[*at..]`, and step over it.
fn check_sum(src: &[u8], at: &mut usize, data: &[u8], what: &str) -> Result<()> {
    let sum = read_u32(src, *at).with_context(|| format!("{what} is truncated"))?;
    *at += 4;
    ensure!(XxHash32::oneshot(0, data) == sum, "{what} does not match");
    Ok(())
}

fn read_u32(src: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(
        src.get(at..at.checked_add(4)?)?.try_into().ok()?,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use lz4_flex::frame::{BlockMode, BlockSize, FrameEncoder, FrameInfo};
    use std::io::Write;

    /// Compressible bytes with some noise, `n` long.
    fn data(n: usize, seed: u64) -> Vec<u8> {
        let mut s = seed;
        (0..n)
            .map(|i| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                if s.is_multiple_of(4) {
                    s as u8
                } else {
                    (i / 7) as u8
                }
            })
            .collect()
    }

    fn encode(bytes: &[u8], info: FrameInfo) -> Vec<u8> {
        let mut w = FrameEncoder::with_frame_info(info, Vec::new());
        w.write_all(bytes).unwrap();
        w.finish().unwrap()
    }

    /// lz4_flex's own frame encoder writes, in every mode, what this decoder reads back.
    #[test]
    fn decodes_what_lz4_flex_encodes() {
        let mut out = Vec::new();
        for (mode, size, checks, n) in [
            (BlockMode::Independent, BlockSize::Max64KB, false, 300_000),
            (BlockMode::Linked, BlockSize::Max64KB, false, 300_000),
            (BlockMode::Linked, BlockSize::Max64KB, true, 300_000),
            (BlockMode::Linked, BlockSize::Max256KB, true, 700_000),
            (BlockMode::Independent, BlockSize::Max1MB, true, 10),
            (BlockMode::Linked, BlockSize::Max64KB, false, 0),
        ] {
            let want = data(n, n as u64 + 1);
            let info = FrameInfo::new()
                .block_mode(mode)
                .block_size(size)
                .block_checksums(checks)
                .content_checksum(checks)
                .content_size(checks.then_some(n as u64));
            let frame = encode(&want, info);
            let got = decode_frames_into(&frame, &mut out, usize::MAX).unwrap();
            assert!(out[..got] == want[..], "{mode:?} {size:?} {checks}");
            // Two frames in a row (with a skippable frame between) decode to both contents.
            let mut two = frame.clone();
            two.extend_from_slice(&[0x50, 0x2A, 0x4D, 0x18, 3, 0, 0, 0, 9, 9, 9]);
            two.extend_from_slice(&frame);
            let got = decode_frames_into(&two, &mut out, usize::MAX).unwrap();
            assert_eq!(got, 2 * n);
            assert!(out[..n] == want[..] && out[n..got] == want[..]);
            // Content over the limit is an error, whatever the frame.
            if n > 0 {
                let err = decode_frames_into(&frame, &mut out, n - 1).unwrap_err();
                assert!(err.to_string().contains("more than"), "{err}");
                assert_eq!(decode_frames_into(&frame, &mut out, n).unwrap(), n);
            }
        }
    }

    /// Every cut and every flipped byte of a frame with checksums is an error, never a panic
    /// or a silent change.
    #[test]
    fn corrupt_frames_are_errors() {
        let want = data(150_000, 7);
        let info = FrameInfo::new()
            .block_mode(BlockMode::Linked)
            .block_checksums(true)
            .content_checksum(true);
        let frame = encode(&want, info);
        let mut out = Vec::new();
        for cut in (0..frame.len()).step_by(97) {
            assert!(
                decode_frames_into(&frame[..cut.max(1)], &mut out, usize::MAX).is_err(),
                "cut {cut}"
            );
        }
        for i in (0..frame.len()).step_by(41) {
            let mut bad = frame.clone();
            bad[i] ^= 0x5A;
            if let Ok(n) = decode_frames_into(&bad, &mut out, usize::MAX) {
                panic!("flipped byte {i} decoded to {n} bytes");
            }
        }
        // Without checksums a flipped byte may decode, but never panics.
        let frame = encode(&want, FrameInfo::new().block_mode(BlockMode::Linked));
        for i in (0..frame.len()).step_by(13) {
            let mut bad = frame.clone();
            bad[i] = bad[i].wrapping_add(0x33);
            let _ = decode_frames_into(&bad, &mut out, usize::MAX);
        }
    }
}
