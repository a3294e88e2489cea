//! Target mode's colour cue: which new box stage 1 looks at first when its per-frame budget
//! cannot take them all (`track.classify_per_frame`). Colour indexing (Swain and Ballard,
//! IJCV 1991): the histogram intersection of a box's colours with the target's stored views'
//! colours, on rg chromaticity so that shading and brightness matter less. Only an order:
//! the instance is still stage 1's answer.

use posepipe_ipc::msg::FrameHeader;
use posepipe_modeldb::ModelDb;

use crate::objects::FrameObject;

/// Bins per chromaticity axis.
const BINS: usize = 8;
/// Pixels darker than this (sum of R, G, B) carry no reliable chromaticity.
const MIN_SUM: u32 = 48;

/// A normalised rg-chromaticity histogram.
#[derive(Debug, Clone, PartialEq)]
pub struct Chromaticity([f32; BINS * BINS]);

impl Chromaticity {
    /// The histogram of `colours` (RGB8), `None` when none is bright enough.
    pub fn of_colours(colours: impl IntoIterator<Item = [u8; 3]>) -> Option<Chromaticity> {
        let mut bins = [0f32; BINS * BINS];
        let mut n = 0u32;
        for [r, g, b] in colours {
            let sum = r as u32 + g as u32 + b as u32;
            if sum < MIN_SUM {
                continue;
            }
            let bin = |c: u8| ((c as usize * BINS) / (sum as usize + 1)).min(BINS - 1);
            bins[bin(r) * BINS + bin(g)] += 1.0;
            n += 1;
        }
        if n == 0 {
            return None;
        }
        bins.iter_mut().for_each(|v| *v /= n as f32);
        Some(Chromaticity(bins))
    }

    /// Histogram intersection: 1 for equal histograms, 0 for disjoint ones.
    pub fn intersection(&self, other: &Chromaticity) -> f32 {
        self.0.iter().zip(&other.0).map(|(a, b)| a.min(*b)).sum()
    }
}

/// The colours of every stored view of instance `id`.
pub fn of_instance(db: &ModelDb, id: u32) -> Option<Chromaticity> {
    let object = db.object(id)?;
    let colours = object
        .views
        .iter()
        .filter_map(|v| v.fine.colors.as_deref())
        .flatten()
        .copied();
    Chromaticity::of_colours(colours)
}

/// The colours of an object of a frame: a proposal's pixels, else every pixel of its box
/// inside the image. `rgb` is the frame's RGB8 bytes.
pub fn of_object(h: &FrameHeader, rgb: &[u8], o: &FrameObject) -> Option<Chromaticity> {
    let (w, hh) = (h.width as i64, h.height as i64);
    let pixel =
        |i: usize| -> Option<[u8; 3]> { rgb.get(3 * i..3 * i + 3).map(|p| [p[0], p[1], p[2]]) };
    match &o.pixels {
        Some(px) => Chromaticity::of_colours(px.iter().filter_map(|&i| pixel(i as usize))),
        None => {
            let [x, y, bw, bh] = o.bbox.map(i64::from);
            let (x0, x1) = (x.clamp(0, w), (x + bw).clamp(0, w));
            let (y0, y1) = (y.clamp(0, hh), (y + bh).clamp(0, hh));
            let pixels = (y0..y1).flat_map(move |r| (x0..x1).map(move |c| (r * w + c) as usize));
            Chromaticity::of_colours(pixels.filter_map(pixel))
        }
    }
}

/// Per object, how much its colours look like `target`'s (0 where it has none).
pub fn likeness(
    target: &Chromaticity,
    h: &FrameHeader,
    rgb: &[u8],
    objects: &[FrameObject],
) -> Vec<f32> {
    objects
        .iter()
        .map(|o| of_object(h, rgb, o).map_or(0.0, |c| c.intersection(target)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intersection_tells_colours_apart_whatever_their_brightness() {
        let red = Chromaticity::of_colours([[200, 30, 30]; 10]).unwrap();
        let dark_red = Chromaticity::of_colours([[100, 15, 15]; 10]).unwrap();
        let blue = Chromaticity::of_colours([[30, 30, 200]; 10]).unwrap();
        assert!((red.intersection(&dark_red) - 1.0).abs() < 1e-6);
        assert!(red.intersection(&blue) < 1e-6);
        let half = Chromaticity::of_colours([[200, 30, 30], [30, 30, 200]]).unwrap();
        assert!((half.intersection(&red) - 0.5).abs() < 1e-6);
        assert_eq!(Chromaticity::of_colours([[5, 5, 5]]), None, "too dark");
    }

    #[test]
    fn a_box_or_a_proposal_is_read_from_its_own_pixels() {
        // A 4 x 2 image: red on the left half, blue on the right.
        let h = FrameHeader {
            width: 4,
            height: 2,
            ..Default::default()
        };
        let rgb: Vec<u8> = (0..8)
            .flat_map(|i| {
                if i % 4 < 2 {
                    [200, 30, 30]
                } else {
                    [30, 30, 200]
                }
            })
            .collect();
        let red = Chromaticity::of_colours([[200, 30, 30]]).unwrap();
        let boxed = |bbox| FrameObject {
            bbox,
            ..Default::default()
        };
        let proposal = FrameObject {
            pixels: Some(vec![2, 3, 6]),
            ..boxed([0, 0, 4, 2])
        };
        let objects = [
            boxed([0, 0, 2, 2]),
            boxed([-3, 0, 5, 9]),
            proposal,
            boxed([9, 9, 1, 1]),
        ];
        let l = likeness(&red, &h, &rgb, &objects);
        assert_eq!(l, [1.0, 1.0, 0.0, 0.0]);
    }
}
