//! A box's scene points, and the prepared crop as it travels from stage 2 to stage 3.

use posepipe_cloud::rgbd::Intrinsics;
use posepipe_cloud::PointCloud;
use posepipe_ipc::msg::FrameHeader;
use posepipe_registration::pipeline::Fine;

/// Scene points (camera frame, metres, x y z back to back) inside a box of a frame's depth
/// (little-endian u16 per pixel); pixels without depth are left out.
pub fn box_points(h: &FrameHeader, depth: &[u8], bbox: [i32; 4]) -> Vec<f32> {
    pixel_points(h, depth, bbox, |_| true)
}

/// [`box_points`] of the pixels `keep(row-major pixel index)` accepts (a mask).
pub fn pixel_points(
    h: &FrameHeader,
    depth: &[u8],
    bbox: [i32; 4],
    keep: impl Fn(usize) -> bool,
) -> Vec<f32> {
    let (w, hh) = (h.width as i32, h.height as i32);
    let [fx, fy, cx, cy] = h.intrinsics;
    let k = Intrinsics { fx, fy, cx, cy };
    let [x, y, bw, bh] = bbox;
    let mut out = Vec::new();
    if depth.len() < (w.max(0) as usize) * (hh.max(0) as usize) * 2 {
        return out;
    }
    for r in y.max(0)..(y.saturating_add(bh)).min(hh) {
        for c in x.max(0)..(x.saturating_add(bw)).min(w) {
            let i = (r * w + c) as usize;
            let d = u16::from_le_bytes([depth[2 * i], depth[2 * i + 1]]);
            if d == 0 || !keep(i) {
                continue;
            }
            out.extend_from_slice(&k.unproject(c as f32, r as f32, d as f32 * h.depth_scale_m));
        }
    }
    out
}

/// Floats per point of a job's scene points: x, y, z and the colour.
pub const JOB_STRIDE: usize = posepipe_ipc::topics::JOB_STRIDE;

/// An RGB8 colour as one float: `0xRRGGBB`, exact (below 2^24).
pub fn pack_rgb(c: [u8; 3]) -> f32 {
    ((c[0] as u32) << 16 | (c[1] as u32) << 8 | c[2] as u32) as f32
}

pub fn unpack_rgb(v: f32) -> [u8; 3] {
    let v = v as u32;
    [(v >> 16) as u8, (v >> 8) as u8, v as u8]
}

/// A box's scene points with their colours ([`JOB_STRIDE`] floats a point): what a job
/// carries. `rgb` is the frame's RGB8 bytes.
pub fn box_cloud(h: &FrameHeader, rgb: &[u8], depth: &[u8], bbox: [i32; 4]) -> Vec<f32> {
    let (w, hh) = (h.width as i32, h.height as i32);
    let [x, y, bw, bh] = bbox;
    let pixels: Vec<u32> = (y.max(0)..y.saturating_add(bh).min(hh))
        .flat_map(|r| (x.max(0)..x.saturating_add(bw).min(w)).map(move |c| (r * w + c) as u32))
        .collect();
    pixels_cloud(h, rgb, depth, &pixels)
}

/// The scene points of a proposal's `pixels` with their colours ([`JOB_STRIDE`] floats a
/// point); pixels without depth or outside the image are left out.
pub fn pixels_cloud(h: &FrameHeader, rgb: &[u8], depth: &[u8], pixels: &[u32]) -> Vec<f32> {
    let (w, n) = (h.width as usize, h.width as usize * h.height as usize);
    if rgb.len() < n * 3 || depth.len() < n * 2 || w == 0 {
        return Vec::new();
    }
    let [fx, fy, cx, cy] = h.intrinsics;
    let k = Intrinsics { fx, fy, cx, cy };
    let mut out = Vec::with_capacity(pixels.len() * JOB_STRIDE);
    for &i in pixels.iter().filter(|&&i| (i as usize) < n) {
        let i = i as usize;
        let d = u16::from_le_bytes([depth[2 * i], depth[2 * i + 1]]);
        if d == 0 {
            continue;
        }
        let p = k.unproject((i % w) as f32, (i / w) as f32, d as f32 * h.depth_scale_m);
        let c = pack_rgb([rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]]);
        out.extend_from_slice(&[p[0], p[1], p[2], c]);
    }
    out
}

/// A coloured cloud from a job's points ([`JOB_STRIDE`] floats a point).
pub fn cloud_of(job: &[f32]) -> PointCloud {
    let rows = job.chunks_exact(JOB_STRIDE);
    let mut c = PointCloud::from_points(rows.clone().map(|p| [p[0], p[1], p[2]]).collect());
    c.colors = Some(rows.map(|p| unpack_rgb(p[3])).collect());
    c
}

/// Floats per point of a prepared crop in a message: x, y, z, nx, ny, nz, colour.
pub const FINE_STRIDE: usize = posepipe_ipc::topics::COARSE_STRIDE;

/// The `i`-th float of a prepared crop's payload (for filling a loaned sample in place).
pub fn fine_float(fine: &PointCloud, i: usize) -> f32 {
    let (p, k) = (i / FINE_STRIDE, i % FINE_STRIDE);
    match k {
        0..=2 => fine.points[p][k],
        3..=5 => fine.normals.as_ref().map_or(0.0, |n| n[p][k - 3]),
        _ => fine.colors.as_ref().map_or(0.0, |c| pack_rgb(c[p])),
    }
}

/// The prepared crop back from a payload (a trailing partial point is ignored).
pub fn fine_of(payload: &[f32]) -> Fine {
    let rows = payload.chunks_exact(FINE_STRIDE);
    let mut cloud = PointCloud::from_points(rows.clone().map(|r| [r[0], r[1], r[2]]).collect());
    cloud.normals = Some(rows.clone().map(|r| [r[3], r[4], r[5]]).collect());
    cloud.colors = Some(rows.map(|r| unpack_rgb(r[6])).collect());
    Fine::new(cloud)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_prepared_crop_survives_its_payload() {
        let mut c = PointCloud::from_points(vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        c.normals = Some(vec![[0.0, 0.0, 1.0], [0.6, 0.8, 0.0]]);
        c.colors = Some(vec![[255, 0, 7], [1, 254, 255]]);
        let payload: Vec<f32> = (0..c.len() * FINE_STRIDE)
            .map(|i| fine_float(&c, i))
            .collect();
        let back = fine_of(&payload);
        assert_eq!(back.points, c.points);
        assert_eq!(back.normals, c.normals);
        assert_eq!(back.colors, c.colors);
        for v in [[0, 0, 0], [255, 255, 255], [18, 52, 86]] {
            assert_eq!(unpack_rgb(pack_rgb(v)), v);
        }
    }

    #[test]
    fn box_points_clip_to_the_image_and_skip_missing_depth() {
        let h = FrameHeader {
            width: 2,
            height: 2,
            intrinsics: [1.0, 1.0, 0.0, 0.0],
            depth_scale_m: 0.001,
            ..Default::default()
        };
        let depth: Vec<u8> = [1000u16, 0, 2000, 500]
            .iter()
            .flat_map(|d| d.to_le_bytes())
            .collect();
        let pts = box_points(&h, &depth, [-5, -5, 100, 100]);
        assert_eq!(pts, vec![0.0, 0.0, 1.0, 0.0, 2.0, 2.0, 0.5, 0.5, 0.5]);
        assert!(box_points(&h, &depth[..3], [0, 0, 2, 2]).is_empty());
        let rgb: Vec<u8> = (0..12).collect();
        let job = box_cloud(&h, &rgb, &depth, [0, 0, 2, 2]);
        assert_eq!(job.len(), 3 * JOB_STRIDE);
        let c = cloud_of(&job);
        assert_eq!(c.points.len(), 3);
        assert_eq!(c.colors.unwrap(), vec![[0, 1, 2], [6, 7, 8], [9, 10, 11]]);
    }
}
