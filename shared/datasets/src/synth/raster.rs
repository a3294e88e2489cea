//! A small z-buffer rasterizer: perspective-correct texture coordinates, flat Lambert shading,
//! per-pixel instance ids. Pixel (u, v) has its centre at integer coordinates (OpenCV).

use nalgebra::Matrix4;
use posepipe_cloud::rgbd::Intrinsics;

use super::shapes::TexturedMesh;

/// Render targets of one image.
pub struct Frame {
    pub width: usize,
    pub height: usize,
    /// Camera z in metres; `f32::INFINITY` where nothing was drawn.
    pub depth: Vec<f32>,
    pub rgb: Vec<[u8; 3]>,
    /// Which instance drew the pixel (`u16::MAX`: none).
    pub id: Vec<u16>,
}

impl Frame {
    pub fn new(width: usize, height: usize) -> Frame {
        Frame {
            width,
            height,
            depth: vec![f32::INFINITY; width * height],
            rgb: vec![[0; 3]; width * height],
            id: vec![u16::MAX; width * height],
        }
    }
}

/// Nearest z drawn; triangles with a vertex closer than this are skipped (no clipping needed
/// for the scenes generated here, which keep the camera well away from every object).
const NEAR_M: f32 = 0.05;

/// Draws `mesh` posed by `camera_from_model` with instance id `id`. With `colour` false only
/// depth and ids are written (for per-object visibility counts).
pub fn draw(
    frame: &mut Frame,
    k: &Intrinsics,
    mesh: &TexturedMesh,
    camera_from_model: &Matrix4<f64>,
    id: u16,
    colour: bool,
) {
    let cam: Vec<[f32; 3]> = mesh
        .positions
        .iter()
        .map(|p| {
            let v = camera_from_model
                * nalgebra::Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
            [v[0] as f32, v[1] as f32, v[2] as f32]
        })
        .collect();
    // Light from above the camera, slightly to the left.
    let light = {
        let l = [-0.3f32, -0.8, -0.5];
        let n = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
        l.map(|x| x / n)
    };
    for tri in &mesh.triangles {
        let [a, b, c] = tri.map(|i| cam[i as usize]);
        if a[2] < NEAR_M || b[2] < NEAR_M || c[2] < NEAR_M {
            continue;
        }
        let proj = |p: [f32; 3]| [k.fx * p[0] / p[2] + k.cx, k.fy * p[1] / p[2] + k.cy];
        let (pa, pb, pc) = (proj(a), proj(b), proj(c));
        let area = (pb[0] - pa[0]) * (pc[1] - pa[1]) - (pb[1] - pa[1]) * (pc[0] - pa[0]);
        if area.abs() < 1e-9 {
            continue;
        }
        let xmin = pa[0].min(pb[0]).min(pc[0]).floor().max(0.0) as i64;
        let xmax = pa[0]
            .max(pb[0])
            .max(pc[0])
            .ceil()
            .min(frame.width as f32 - 1.0) as i64;
        let ymin = pa[1].min(pb[1]).min(pc[1]).floor().max(0.0) as i64;
        let ymax = pa[1]
            .max(pb[1])
            .max(pc[1])
            .ceil()
            .min(frame.height as f32 - 1.0) as i64;
        if xmin > xmax || ymin > ymax {
            continue;
        }
        // Flat shading from the face normal, two-sided.
        let e1 = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let e2 = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        let n = [
            e1[1] * e2[2] - e1[2] * e2[1],
            e1[2] * e2[0] - e1[0] * e2[2],
            e1[0] * e2[1] - e1[1] * e2[0],
        ];
        let nl = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-12);
        let lambert = ((n[0] * light[0] + n[1] * light[1] + n[2] * light[2]) / nl).abs();
        let shade = 0.35 + 0.65 * lambert;
        let [ua, ub, uc] = tri.map(|i| mesh.uvs[i as usize]);
        let (iza, izb, izc) = (1.0 / a[2], 1.0 / b[2], 1.0 / c[2]);
        for y in ymin..=ymax {
            for x in xmin..=xmax {
                let (px, py) = (x as f32, y as f32);
                let w0 = ((pb[0] - px) * (pc[1] - py) - (pb[1] - py) * (pc[0] - px)) / area;
                let w1 = ((pc[0] - px) * (pa[1] - py) - (pc[1] - py) * (pa[0] - px)) / area;
                let w2 = 1.0 - w0 - w1;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                let iz = w0 * iza + w1 * izb + w2 * izc;
                let z = 1.0 / iz;
                let idx = y as usize * frame.width + x as usize;
                if z >= frame.depth[idx] {
                    continue;
                }
                frame.depth[idx] = z;
                frame.id[idx] = id;
                if colour {
                    let u = (w0 * ua[0] * iza + w1 * ub[0] * izb + w2 * uc[0] * izc) / iz;
                    let v = (w0 * ua[1] * iza + w1 * ub[1] * izb + w2 * uc[1] * izc) / iz;
                    let t = mesh.texture.sample(u, v);
                    frame.rgb[idx] = t.map(|c| (c * shade * 255.0).round().clamp(0.0, 255.0) as u8);
                }
            }
        }
    }
}
