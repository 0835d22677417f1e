//! The GIF frames of [`super`]'s pictures: each frame as the rectangle of pixels that changed
//! since the last, with a palette of its own ([`Differ`]); the `gif` crate LZW-codes and
//! writes them.
//!
//! Why not plotters' GIF backend: it quantises every whole frame with NeuQuant (≈ 140 ms a
//! frame, 21 s and 5 MB for the 150 frames of the default run, where drawing one takes
//! ≈ 3 ms). A frame's picture holds a few dozen colours, so an exact palette of the changed
//! pixels is both faster and lossless.

use std::collections::HashMap;

/// A multiplicative hash for the colour tables (the default SipHash dominates their cost;
/// nothing here is adversarial).
#[derive(Default)]
struct ColourHash(u64);

impl std::hash::Hasher for ColourHash {
    fn finish(&self) -> u64 {
        // Fold the product's high half in: the table indexes by the low bits.
        self.0 ^ (self.0 >> 32)
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u32(u32::from(b));
        }
    }
    fn write_u32(&mut self, v: u32) {
        self.0 = (self.0.rotate_left(5) ^ u64::from(v)).wrapping_mul(0x517c_c1b7_2722_0a95);
    }
}

type ColourMap<V> = HashMap<u32, V, std::hash::BuildHasherDefault<ColourHash>>;

/// Turns frames of one size (BGRX pixels, as plotters draws them) into GIF frames: the first
/// whole, every later one only the rectangle of pixels that changed, the unchanged ones in it
/// transparent (disposal "keep": a viewer draws each frame over the last). Each frame has its
/// own palette: its changed pixels' colours exactly, in the order they first appear, when
/// there are at most 255 of them, else the 255 most frequent (ties to the smaller colour),
/// with every other colour drawn as the nearest of those (RGB distance); one more entry is
/// the transparent one. Deterministic: the same frames give the same bytes.
#[derive(Debug)]
pub struct Differ {
    size: (u16, u16),
    delay_cs: u16,
    /// The last frame (BGRX), empty before the first.
    previous: Vec<u8>,
    /// The changed rectangle as palette slots (kept to reuse its memory).
    slots: Vec<u32>,
}

/// No colour: a pixel that did not change, or no pixel yet.
const UNCHANGED: u32 = u32::MAX;

/// A BGRX pixel's colour, 0x00RRGGBB (the X byte is not part of it).
fn colour(p: &[u8; 4]) -> u32 {
    u32::from_le_bytes(*p) & 0x00ff_ffff
}

/// A row of BGRX bytes as pixels.
fn pixels(row: &[u8]) -> &[[u8; 4]] {
    row.as_chunks::<4>().0
}

impl Differ {
    /// Frames of `size` pixels, each shown `delay_cs` hundredths of a second.
    pub fn new(size: (u16, u16), delay_cs: u16) -> Self {
        Self {
            size,
            delay_cs,
            previous: Vec::new(),
            slots: Vec::new(),
        }
    }

    /// The GIF frame (palette and indices, not yet LZW-coded) that turns the last frame into
    /// `bgrx`.
    pub fn frame(&mut self, bgrx: &[u8]) -> gif::Frame<'static> {
        let (w, h) = (usize::from(self.size.0), usize::from(self.size.1));
        assert_eq!(bgrx.len(), 4 * w * h, "a frame of {w} × {h} BGRX pixels");
        let first = self.previous.is_empty();
        if first {
            // Every pixel differs from its complement: the first frame is whole.
            self.previous = bgrx.iter().map(|b| !b).collect();
        }
        let (cur, prev) = (bgrx, &self.previous);
        let rect = changed(cur, prev, w, h);
        let (colours, counts) = assign_slots(cur, prev, w, &rect, &mut self.slots);
        let (kept, index) = palette(&colours, &counts);
        let transparent = kept.len() as u8;
        let mut palette: Vec<u8> = kept.iter().flat_map(|&c| rgb(c)).collect();
        palette.extend([255, 255, 255]);
        let buffer: Vec<u8> = self
            .slots
            .iter()
            .map(|&s| match s {
                NONE => transparent,
                s => index[s as usize],
            })
            .collect();
        self.previous.copy_from_slice(bgrx);
        let Rect { x0, y0, x1, y1 } = rect;
        gif::Frame {
            delay: self.delay_cs,
            dispose: gif::DisposalMethod::Keep,
            transparent: (!first).then_some(transparent),
            left: x0 as u16,
            top: y0 as u16,
            width: (x1 - x0) as u16,
            height: (y1 - y0) as u16,
            palette: Some(palette),
            buffer: std::borrow::Cow::Owned(buffer),
            ..gif::Frame::default()
        }
    }
}

/// A rectangle of pixels, [x0, x1) × [y0, y1).
#[derive(Debug, Clone, Copy)]
struct Rect {
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
}

/// The rectangle of pixels of `cur` whose colour differs from `prev`'s (frames of `w` × `h`
/// BGRX pixels); one pixel at the corner when nothing changed (one transparent pixel).
fn changed(cur: &[u8], prev: &[u8], w: usize, h: usize) -> Rect {
    let (mut x0, mut y0, mut x1, mut y1) = (w, h, 0, 0);
    for y in 0..h {
        let (row, old) = (
            &cur[4 * w * y..4 * w * (y + 1)],
            &prev[4 * w * y..4 * w * (y + 1)],
        );
        if row == old {
            continue;
        }
        let differs = pixels(row)
            .iter()
            .zip(pixels(old))
            .map(|(a, b)| colour(a) != colour(b));
        let Some(a) = differs.clone().position(|d| d) else {
            continue; // only X bytes differ
        };
        let b = w - differs.rev().position(|d| d).unwrap_or(0);
        (x0, x1, y0, y1) = (x0.min(a), x1.max(b), y0.min(y), y + 1);
    }
    if x1 <= x0 {
        (x0, y0, x1, y1) = (0, 0, 1, 1);
    }
    Rect { x0, y0, x1, y1 }
}

/// A pixel of the rectangle that did not change: no slot.
const NONE: u32 = u32::MAX;

/// One pass over `rect` of frames `w` pixels wide: each changed pixel's colour gets a slot in
/// the order colours first appear, and is counted; `slots` becomes the rectangle as slots
/// ([`NONE`]: unchanged). Returns the colours (0x00RRGGBB) by slot and their counts.
fn assign_slots(
    cur: &[u8],
    prev: &[u8],
    w: usize,
    rect: &Rect,
    slots: &mut Vec<u32>,
) -> (Vec<u32>, Vec<u32>) {
    let Rect { x0, y0, x1, y1 } = *rect;
    let span = x1 - x0;
    let mut slot_of: ColourMap<u32> = ColourMap::default();
    let (mut colours, mut counts): (Vec<u32>, Vec<u32>) = (Vec::new(), Vec::new());
    slots.clear();
    slots.resize(span * (y1 - y0), NONE);
    let mut last = (UNCHANGED, NONE);
    for (out, y) in slots.chunks_exact_mut(span).zip(y0..y1) {
        let r = 4 * (w * y + x0)..4 * (w * y + x1);
        let (row, old) = (pixels(&cur[r.clone()]), pixels(&prev[r]));
        for ((slot, c), o) in out.iter_mut().zip(row).zip(old) {
            let c = colour(c);
            if c == colour(o) {
                continue;
            }
            if c != last.0 {
                let next = colours.len() as u32;
                let s = *slot_of.entry(c).or_insert(next);
                if s == next {
                    colours.push(c);
                    counts.push(0);
                }
                last = (c, s);
            }
            counts[last.1 as usize] += 1;
            *slot = last.1;
        }
    }
    (colours, counts)
}

/// A colour 0x00RRGGBB as RGB bytes.
fn rgb(c: u32) -> [u8; 3] {
    [(c >> 16) as u8, (c >> 8) as u8, c as u8]
}

/// The palette of `colours` (by slot, `counts` of each): every colour in order of
/// appearance, or the 255 most frequent (ties to the smaller colour) and each other colour
/// as the nearest of those. Returns the palette's colours and each slot's palette index.
fn palette(colours: &[u32], counts: &[u32]) -> (Vec<u32>, Vec<u8>) {
    if colours.len() <= 255 {
        return (
            colours.to_vec(),
            (0..colours.len()).map(|k| k as u8).collect(),
        );
    }
    let mut order: Vec<usize> = (0..colours.len()).collect();
    order.sort_unstable_by(|&a, &b| counts[b].cmp(&counts[a]).then(colours[a].cmp(&colours[b])));
    let kept: Vec<u32> = order[..255].iter().map(|&k| colours[k]).collect();
    let distance = |a: u32, b: u32| -> i32 {
        let (a, b) = (rgb(a), rgb(b));
        (0..3)
            .map(|j| (i32::from(a[j]) - i32::from(b[j])).pow(2))
            .sum()
    };
    let mut index = vec![0u8; colours.len()];
    for (rank, &k) in order.iter().enumerate() {
        index[k] = match rank < 255 {
            true => rank as u8,
            false => (0..255)
                .min_by_key(|&m| distance(kept[m], colours[k]))
                .unwrap_or(0) as u8,
        };
    }
    (kept, index)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Encodes `frames` (BGRX, `size`) with a [`Differ`] and decodes them with the `gif`
    /// crate, composed as a viewer shows them: RGBA per frame.
    fn round_trip(
        size: (u16, u16),
        frames: &[Vec<u8>],
    ) -> (Vec<gif::Frame<'static>>, Vec<Vec<u8>>) {
        let mut file = Vec::new();
        let mut coded = Vec::new();
        {
            let mut e = gif::Encoder::new(&mut file, size.0, size.1, &[]).unwrap();
            let mut differ = Differ::new(size, 10);
            for f in frames {
                let frame = differ.frame(f);
                e.write_frame(&frame).unwrap();
                coded.push(frame);
            }
        }
        let mut options = gif::DecodeOptions::new();
        options.set_color_output(gif::ColorOutput::RGBA);
        let mut d = options.read_info(&file[..]).unwrap();
        let (w, h) = (usize::from(size.0), usize::from(size.1));
        let mut canvas = vec![0u8; 4 * w * h];
        let mut shown = Vec::new();
        while let Some(f) = d.read_next_frame().unwrap() {
            for y in 0..usize::from(f.height) {
                for x in 0..usize::from(f.width) {
                    let src = 4 * (y * usize::from(f.width) + x);
                    if f.buffer[src + 3] == 0 {
                        continue; // transparent: the last frame shows through
                    }
                    let dst = 4 * ((y + usize::from(f.top)) * w + x + usize::from(f.left));
                    canvas[dst..dst + 4].copy_from_slice(&f.buffer[src..src + 4]);
                }
            }
            shown.push(canvas.clone());
        }
        (coded, shown)
    }

    /// BGRX → RGBA as the decoder gives it.
    fn rgba(bgrx: &[u8]) -> Vec<u8> {
        bgrx.chunks(4)
            .flat_map(|p| [p[2], p[1], p[0], 255])
            .collect()
    }

    #[test]
    fn a_frame_codes_only_the_rectangle_that_changed_and_shows_exactly() {
        let (w, h) = (40u16, 30u16);
        let first: Vec<u8> = (0..usize::from(w) * usize::from(h))
            .flat_map(|i| [(i % 7 * 30) as u8, (i % 5 * 40) as u8, 200, 0])
            .collect();
        let mut second = first.clone();
        for (x, y) in [(5usize, 3usize), (12, 9), (7, 4)] {
            let i = 4 * (y * usize::from(w) + x);
            second[i..i + 3].copy_from_slice(&[1, 2, 3]);
        }
        let mut third = second.clone();
        third[3] = 99; // the X byte only: no colour changed
        let (coded, shown) = round_trip((w, h), &[first.clone(), second.clone(), third]);
        assert_eq!(
            (coded[0].left, coded[0].top, coded[0].width, coded[0].height),
            (0, 0, w, h)
        );
        assert_eq!(
            (coded[1].left, coded[1].top, coded[1].width, coded[1].height),
            (5, 3, 8, 7),
            "the rectangle around the three changed pixels"
        );
        assert_eq!((coded[2].width, coded[2].height), (1, 1), "nothing changed");
        assert_eq!(shown[0], rgba(&first));
        assert_eq!(shown[1], rgba(&second));
        assert_eq!(shown[2], rgba(&second));
    }

    #[test]
    fn more_than_255_colours_keep_the_most_frequent_and_draw_the_rest_as_the_nearest() {
        let (w, h) = (64u16, 64u16);
        // 4096 pixels: colour 0x0000ff on half of them, then 2048 colours once each.
        let frame: Vec<u8> = (0..4096u32)
            .flat_map(|i| match i % 2 {
                0 => [255, 0, 0, 0],
                _ => [(i / 2 % 256) as u8, (i / 512) as u8, 7, 0],
            })
            .collect();
        let (coded, shown) = round_trip((w, h), std::slice::from_ref(&frame));
        assert_eq!(coded[0].palette.as_ref().unwrap().len(), 3 * 256);
        let want = rgba(&frame);
        let mut exact = 0;
        for (got, want) in shown[0].chunks(4).zip(want.chunks(4)) {
            let d: i32 = (0..3)
                .map(|j| (i32::from(got[j]) - i32::from(want[j])).abs())
                .sum();
            assert!(d <= 48, "a colour drawn as a far one: {got:?} for {want:?}");
            exact += usize::from(d == 0);
        }
        assert!(exact >= 2048 + 254, "the kept colours are exact: {exact}");
    }
}
