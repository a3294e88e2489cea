//! Bridges: a crease found with gaps (noise, a stretch where the two surfaces meet at a
//! shallow angle) leaves the two objects joined through the gaps by strips a few pixels
//! wide. Near a crease (within `crease_arm_px + bridge_px`), the object mask is opened: on
//! 2 x 2 blocks, the pixels within about `bridge_px` of an edge (no object point, a crease,
//! a depth jump, the image's border) are held out while the components are found, the
//! cores under `min_points` are dropped, and every held-out pixel then joins the core it
//! continues in depth (grown back step by step). A strip narrower than twice `bridge_px`
//! has no core of its own and so joins nothing to anything. Two parts so parted are one
//! object again when one could not be an object alone or together they are barely larger
//! than the larger (`rejoin`). Away from creases the mask is not touched (a mug's handle
//! stays with its mug).

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use rayon::prelude::*;

use crate::{components, DetectParams, Part};

/// Component labels of the object points `above` (see [`crate::components`]), with the
/// bridges near the `creased` pixels broken, and the pairs of labels so parted.
pub(crate) fn labels(
    above: &[Option<[f32; 3]>],
    creased: &[bool],
    w: usize,
    h: usize,
    p: &DetectParams,
) -> (Vec<u32>, Vec<(u32, u32)>) {
    let r = p.bridge_px;
    if r == 0 {
        return (components(above, w, h, p, |_| true).0, Vec::new());
    }
    // On 2 x 2 blocks (as the creases are found): the blocks within `crease_arm_px + r`
    // of a crease's, and of those the ones within `r` of an edge (no object point, the
    // image's border, a depth jump to a 4-neighbour).
    let (bw, bh) = (w.div_ceil(2), h.div_ceil(2));
    let block_of = |i: usize| (i / w / 2) * bw + (i % w) / 2;
    let crease_pixels: Vec<usize> = creased
        .par_iter()
        .enumerate()
        .with_min_len(4096)
        .filter_map(|(i, &c)| c.then_some(i))
        .collect();
    if crease_pixels.is_empty() {
        return (components(above, w, h, p, |_| true).0, Vec::new());
    }
    // The blocks near a crease, marked window by window from the crease's blocks (few:
    // the work follows the creases, not the image).
    let mut near = vec![false; bw * bh];
    let mut near_blocks = Vec::new();
    let reach = (p.crease_arm_px + r).div_ceil(2);
    for &i in &crease_pixels {
        let b = block_of(i);
        let (x, y) = (b % bw, b / bw);
        for ny in y.saturating_sub(reach)..(y + reach + 1).min(bh) {
            for nx in x.saturating_sub(reach)..(x + reach + 1).min(bw) {
                let n = ny * bw + nx;
                if !near[n] {
                    near[n] = true;
                    near_blocks.push(n);
                }
            }
        }
    }
    let pixels_of = |b: usize| {
        let (x, y) = (2 * (b % bw), 2 * (b / bw));
        [(x, y), (x + 1, y), (x, y + 1), (x + 1, y + 1)]
            .into_iter()
            .filter(move |&(x, y)| x < w && y < h)
            .map(move |(x, y)| y * w + x)
    };
    let is_edge = |i: usize| match above[i] {
        None => true,
        Some(a) => {
            let (c, row) = (i % w, i / w);
            c == 0
                || row == 0
                || c + 1 == w
                || row + 1 == h
                || neighbours(w, h, i).any(|j| above[j].is_none_or(|b| !p.continuous(a[2], b[2])))
        }
    };
    // Per block, once asked: whether one of its pixels is an edge (0: not asked yet).
    let mut edge = vec![0u8; bw * bh];
    let mut edge_of = |b: usize| {
        if edge[b] == 0 {
            edge[b] = 1 + pixels_of(b).any(is_edge) as u8;
        }
        edge[b] == 2
    };
    let rb = r.div_ceil(2);
    near_blocks.sort_unstable();
    let mut held = Vec::new();
    for &b in &near_blocks {
        let (x, y) = (b % bw, b / bw);
        let edgy = (y.saturating_sub(rb)..(y + rb + 1).min(bh))
            .any(|ny| (x.saturating_sub(rb)..(x + rb + 1).min(bw)).any(|nx| edge_of(ny * bw + nx)))
            || x < rb
            || y < rb
            || x + rb >= bw
            || y + rb >= bh;
        if edgy {
            held.extend(pixels_of(b).filter(|&i| above[i].is_some()));
        }
    }
    let mut is_held = vec![false; w * h];
    for &i in &held {
        is_held[i] = true;
    }
    let (mut labels, mut sizes) = components(above, w, h, p, |i| !is_held[i]);
    // A core beside a held pixel too small to be an object is no core: its pixels are
    // grown back too (found by a flood over its label, it being small).
    let mut free = held.clone();
    for &i in &held {
        for j in neighbours(w, h, i) {
            let l = labels[j];
            if l != NONE && sizes[l as usize] < p.min_points as u32 {
                sizes[l as usize] = u32::MAX;
                let start = free.len();
                labels[j] = NONE;
                free.push(j);
                let mut k = start;
                while k < free.len() {
                    for n in neighbours(w, h, free[k]) {
                        if labels[n] == l {
                            labels[n] = NONE;
                            free.push(n);
                        }
                    }
                    k += 1;
                }
            }
        }
    }
    free.sort_unstable();
    // Grow the cores back over the free pixels, breadth first from their labelled
    // neighbours in index order (so the outcome depends on nothing else).
    let mut seeds: Vec<usize> = free
        .iter()
        .flat_map(|&i| neighbours(w, h, i))
        .filter(|&j| labels[j] != NONE)
        .collect();
    seeds.sort_unstable();
    seeds.dedup();
    let mut queue: VecDeque<usize> = seeds.into();
    flood(above, &mut labels, w, h, p, &mut queue);
    // What no core reached (a small object near a crease, wholly within `bridge_px` of an
    // edge) forms components of its own, each labelled by its first pixel (no core's
    // label: that is one of the core's own pixels).
    for &i in &free {
        if labels[i] == NONE {
            labels[i] = i as u32;
            queue.push_back(i);
            flood(above, &mut labels, w, h, p, &mut queue);
        }
    }
    let pairs = parted(above, &labels, &free, w, h, p);
    (labels, pairs)
}

/// The pairs of labels the opening parted: a free pixel beside a pixel of another label,
/// continuous in depth (ascending).
fn parted(
    above: &[Option<[f32; 3]>],
    labels: &[u32],
    free: &[usize],
    w: usize,
    h: usize,
    p: &DetectParams,
) -> Vec<(u32, u32)> {
    let mut pairs = BTreeSet::new();
    for &i in free {
        let (l, z) = (
            labels[i],
            above[i].expect("free pixels are object points")[2],
        );
        for j in neighbours(w, h, i) {
            let m = labels[j];
            if m != NONE && m != l && above[j].is_some_and(|q| p.continuous(z, q[2])) {
                pairs.insert((l.min(m), l.max(m)));
            }
        }
    }
    pairs.into_iter().collect()
}

/// Joins again two parts the opening parted (`parted`, by label; `parts` with their labels,
/// in order) that are one object: one of them could not be an object alone (not
/// `supported`: it neither rests on the surface nor has its bottom hidden by a nearer
/// object; a flashlight's head on its body, the step between them creased), or both
/// together are barely larger than the larger (the 3-D box's diagonal within
/// `merge_growth`: a mug's handle facing the camera, creased on both sides, leaves two
/// narrow strips beside it that the opening cuts too).
pub(crate) fn rejoin(
    parts: Vec<(u32, Part)>,
    parted: &[(u32, u32)],
    p: &DetectParams,
    supported: impl Fn(&Part) -> bool,
) -> Vec<Part> {
    let index: BTreeMap<u32, usize> = parts
        .iter()
        .enumerate()
        .map(|(k, (l, _))| (*l, k))
        .collect();
    let mut slots: Vec<Option<Part>> = parts.into_iter().map(|(_, part)| Some(part)).collect();
    let mut into: Vec<usize> = (0..slots.len()).collect();
    let root = |mut k: usize, into: &[usize]| {
        while into[k] != k {
            k = into[k];
        }
        k
    };
    for (a, b) in parted {
        let (Some(&a), Some(&b)) = (index.get(a), index.get(b)) else {
            continue;
        };
        let (a, b) = (root(a, &into), root(b, &into));
        let (a, b) = (a.min(b), a.max(b));
        if a == b {
            continue;
        }
        let (pa, pb) = (
            slots[a].as_ref().expect("a root"),
            slots[b].as_ref().expect("a root"),
        );
        let (_, diagonal) = pa.union_m(pb);
        let one = diagonal <= p.merge_growth * pa.diagonal_m().max(pb.diagonal_m())
            || !supported(pa)
            || !supported(pb);
        if one {
            let pb = slots[b].take().expect("a root");
            slots[a].as_mut().expect("a root").absorb(pb);
            into[b] = a;
        }
    }
    slots.into_iter().flatten().collect()
}

const NONE: u32 = u32::MAX;

/// Breadth first from the pixels in `queue`: each unlabelled object point continuous in
/// depth with a labelled neighbour takes its label.
fn flood(
    above: &[Option<[f32; 3]>],
    labels: &mut [u32],
    w: usize,
    h: usize,
    p: &DetectParams,
    queue: &mut VecDeque<usize>,
) {
    while let Some(i) = queue.pop_front() {
        let z = above[i].expect("a labelled pixel is an object point")[2];
        for j in neighbours(w, h, i) {
            if labels[j] == NONE && above[j].is_some_and(|q| p.continuous(z, q[2])) {
                labels[j] = labels[i];
                queue.push_back(j);
            }
        }
    }
}

/// The 4-neighbours of pixel `i`.
fn neighbours(w: usize, h: usize, i: usize) -> impl Iterator<Item = usize> {
    let (c, r) = (i % w, i / w);
    [
        (c > 0).then(|| i - 1),
        (c + 1 < w).then(|| i + 1),
        (r > 0).then(|| i - w),
        (r + 1 < h).then(|| i + w),
    ]
    .into_iter()
    .flatten()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Plane;

    const W: usize = 120;
    const H: usize = 80;

    /// Object points over columns `xs` and rows `ys`, 500 px focal length, depth `z(x_m)`
    /// around 1 m.
    fn surface(
        above: &mut [Option<[f32; 3]>],
        xs: std::ops::Range<usize>,
        ys: std::ops::Range<usize>,
        z: impl Fn(f32) -> f32,
    ) {
        for y in ys {
            for x in xs.clone() {
                let (xm, ym) = ((x as f32 - 60.0) / 500.0, (y as f32 - 40.0) / 500.0);
                above[y * W + x] = Some([xm, ym, z(xm)]);
            }
        }
    }

    fn crease(
        above: &mut [Option<[f32; 3]>],
        creased: &mut [bool],
        x: usize,
        ys: std::ops::Range<usize>,
    ) {
        for y in ys {
            creased[y * W + x] = true;
            above[y * W + x] = None;
        }
    }

    fn params() -> DetectParams {
        DetectParams {
            min_points: 50,
            ..DetectParams::default()
        }
    }

    /// Two level faces (8 x 12 cm) parted by a crease down column 60 but for a gap of three
    /// rows (a bridge); the left one has a strip two pixels wide hanging off its far side
    /// (a handle), away from the crease.
    fn two_faces() -> (Vec<Option<[f32; 3]>>, Vec<bool>) {
        let mut above = vec![None; W * H];
        let mut creased = vec![false; W * H];
        surface(&mut above, 20..100, 10..70, |_| 1.0);
        surface(&mut above, 5..20, 30..32, |_| 1.0);
        crease(&mut above, &mut creased, 60, 10..38);
        crease(&mut above, &mut creased, 60, 41..70);
        (above, creased)
    }

    /// `labels`' parts, as `propose` makes them (a table 1 cm under the lowest row).
    fn parts_of(above: &[Option<[f32; 3]>], labels: &[u32]) -> Vec<(u32, Part)> {
        let mut groups: BTreeMap<u32, Vec<u32>> = BTreeMap::new();
        for (i, &l) in labels.iter().enumerate().filter(|(_, &l)| l != NONE) {
            groups.entry(l).or_default().push(i as u32);
        }
        let plane = Plane::horizontal(0.07);
        groups
            .into_iter()
            .map(|(l, pixels)| (l, Part::new(pixels, above, W, &plane)))
            .collect()
    }

    #[test]
    fn a_gap_in_a_crease_joins_nothing_but_a_thin_part_away_from_it_stays() {
        let (above, creased) = two_faces();
        let (got, parted) = labels(&above, &creased, W, H, &params());
        let (left, right) = (got[40 * W + 30], got[40 * W + 90]);
        assert_ne!(left, right);
        assert_eq!(parted, vec![(left.min(right), left.max(right))]);
        for (i, q) in above.iter().enumerate() {
            if q.is_some() {
                let x = i % W;
                let want = if x < 60 {
                    left
                } else if x > 60 {
                    right
                } else {
                    got[i]
                };
                assert_eq!(got[i], want, "pixel ({x}, {})", i / W);
                assert!(got[i] == left || got[i] == right);
            }
        }
        // Without the opening the bridge joins them.
        let off = DetectParams {
            bridge_px: 0,
            ..params()
        };
        let (joined, none) = labels(&above, &creased, W, H, &off);
        assert_eq!(joined[40 * W + 30], joined[40 * W + 90]);
        assert!(none.is_empty());
    }

    #[test]
    fn parted_objects_stay_apart_unless_one_cannot_stand_alone() {
        let (above, creased) = two_faces();
        let (got, parted) = labels(&above, &creased, W, H, &params());
        // Together 1.4 times the larger's diagonal, both standing: two objects.
        let both = rejoin(parts_of(&above, &got), &parted, &params(), |_| true);
        assert_eq!(both.len(), 2);
        // The right one neither rests on the surface nor is hidden: part of the left one.
        let right = |part: &Part| part.pixels.contains(&((40 * W + 90) as u32));
        let one = rejoin(parts_of(&above, &got), &parted, &params(), |part| {
            !right(part)
        });
        assert_eq!(one.len(), 1);
    }

    #[test]
    fn a_part_in_front_of_its_object_does_not_part_it() {
        // A cylinder's near half (radius 4 cm) facing the camera, a handle down its middle
        // creased on both sides; only strips two and three rows high join its halves above
        // and below the handle. Opened, the halves part; together they are barely larger
        // than either, so they are one again.
        let mut above = vec![None; W * H];
        let mut creased = vec![false; W * H];
        surface(&mut above, 40..80, 10..70, |x| {
            1.04 - (0.04f32.powi(2) - x * x).max(0.0).sqrt()
        });
        crease(&mut above, &mut creased, 57, 13..68);
        crease(&mut above, &mut creased, 63, 13..68);
        let (got, parted) = labels(&above, &creased, W, H, &params());
        assert!(!parted.is_empty());
        let parts = parts_of(&above, &got);
        assert!(parts.len() >= 2);
        let whole = rejoin(parts, &parted, &params(), |_| true);
        assert_eq!(whole.len(), 1);
        let points = above.iter().filter(|q| q.is_some()).count();
        assert_eq!(whole[0].pixels.len(), points);
    }
}
