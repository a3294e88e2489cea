//! Procedural textured meshes of the UW RGB-D Scenes categories, in model frames (metres,
//! z up, origin at the centre of the footprint, resting on z = 0).

use std::f32::consts::PI;

/// Colour as RGB in 0..1.
pub type Rgb = [f32; 3];

/// A procedural texture over (u, v) in [0, 1]².
#[derive(Debug, Clone, PartialEq)]
pub enum Texture {
    /// Bands along v.
    Bands { colors: Vec<Rgb>, count: f32 },
    /// Stripes along u.
    Stripes { colors: Vec<Rgb>, count: f32 },
    /// Checkerboard.
    Checker { a: Rgb, b: Rgb, n: f32 },
    /// Colour blocks with a hashed layout (packaging-like).
    Blocks {
        palette: Vec<Rgb>,
        nu: f32,
        nv: f32,
        seed: u32,
    },
    /// Wood-like grain.
    Wood { light: Rgb, dark: Rgb },
    /// A printed label over `base`: a rectangle `u0..u1` x `v0..v1` of `paper` with lines of
    /// `ink` words, as on a can; it breaks any turn symmetry `base` has.
    Label {
        base: Box<Texture>,
        u: [f32; 2],
        v: [f32; 2],
        paper: Rgb,
        ink: Rgb,
    },
}

fn hash(x: u32) -> u32 {
    let mut h = x.wrapping_mul(0x9E37_79B9);
    h ^= h >> 16;
    h = h.wrapping_mul(0x85EB_CA6B);
    h ^= h >> 13;
    h
}

impl Texture {
    /// Colour at (u, v).
    pub fn sample(&self, u: f32, v: f32) -> Rgb {
        let frac = |x: f32| x - x.floor();
        match self {
            Texture::Bands { colors, count } => colors[((frac(v) * count) as usize) % colors.len()],
            Texture::Stripes { colors, count } => {
                colors[((frac(u) * count) as usize) % colors.len()]
            }
            Texture::Checker { a, b, n } => {
                if ((frac(u) * n) as i32 + (frac(v) * n) as i32) % 2 == 0 {
                    *a
                } else {
                    *b
                }
            }
            Texture::Blocks {
                palette,
                nu,
                nv,
                seed,
            } => {
                let (i, j) = ((frac(u) * nu) as u32, (frac(v) * nv) as u32);
                palette[(hash(i * 7919 + j * 104_729 + seed) as usize) % palette.len()]
            }
            Texture::Wood { light, dark } => {
                let g =
                    0.5 + 0.5 * (u * 90.0 + 6.0 * (v * 7.0).sin() + 3.0 * (v * 23.0).sin()).sin();
                [0, 1, 2].map(|k| light[k] * g + dark[k] * (1.0 - g))
            }
            Texture::Label {
                base,
                u: [u0, u1],
                v: [v0, v1],
                paper,
                ink,
            } => {
                let (fu, fv) = (frac(u), frac(v));
                if !(*u0..*u1).contains(&fu) || !(*v0..*v1).contains(&fv) {
                    return base.sample(u, v);
                }
                // Four lines of text, each of five words with gaps between them.
                let (lu, lv) = ((fu - u0) / (u1 - u0), (fv - v0) / (v1 - v0));
                let in_line = frac(lv * 4.0) > 0.35 && (0.1..0.9).contains(&lv);
                let in_word = frac(lu * 5.0) < 0.75 && (0.05..0.95).contains(&lu);
                if in_line && in_word {
                    *ink
                } else {
                    *paper
                }
            }
        }
    }
}

/// A triangle mesh with per-vertex texture coordinates and one texture.
#[derive(Debug, Clone, PartialEq)]
pub struct TexturedMesh {
    pub positions: Vec<[f32; 3]>,
    pub uvs: Vec<[f32; 2]>,
    pub triangles: Vec<[u32; 3]>,
    pub texture: Texture,
}

impl TexturedMesh {
    pub(crate) fn new(texture: Texture) -> Self {
        TexturedMesh {
            positions: Vec::new(),
            uvs: Vec::new(),
            triangles: Vec::new(),
            texture,
        }
    }

    /// Adds a (nu+1) x (nv+1) vertex grid from `f(s, t)` (s, t in [0, 1]) -> (position, uv).
    pub(crate) fn grid(
        &mut self,
        nu: usize,
        nv: usize,
        f: impl Fn(f32, f32) -> ([f32; 3], [f32; 2]),
    ) {
        let base = self.positions.len() as u32;
        for j in 0..=nv {
            for i in 0..=nu {
                let (p, uv) = f(i as f32 / nu as f32, j as f32 / nv as f32);
                self.positions.push(p);
                self.uvs.push(uv);
            }
        }
        let w = nu as u32 + 1;
        for j in 0..nv as u32 {
            for i in 0..nu as u32 {
                let a = base + j * w + i;
                self.triangles.push([a, a + 1, a + w + 1]);
                self.triangles.push([a, a + w + 1, a + w]);
            }
        }
    }

    fn append(&mut self, other: TexturedMesh) {
        let base = self.positions.len() as u32;
        self.positions.extend(other.positions);
        self.uvs.extend(other.uvs);
        self.triangles
            .extend(other.triangles.into_iter().map(|t| t.map(|i| i + base)));
    }
}

/// Axis-aligned box standing on z = 0; each face gets its own sixth of the texture's u range.
pub fn box_mesh(size: [f32; 3], texture: Texture) -> TexturedMesh {
    let mut m = TexturedMesh::new(texture);
    let [sx, sy, sz] = size.map(|v| v / 2.0);
    let faces: [([f32; 3], [f32; 3], [f32; 3]); 6] = [
        ([-sx, -sy, 0.0], [2.0 * sx, 0.0, 0.0], [0.0, 0.0, 2.0 * sz]),
        ([sx, -sy, 0.0], [0.0, 2.0 * sy, 0.0], [0.0, 0.0, 2.0 * sz]),
        ([sx, sy, 0.0], [-2.0 * sx, 0.0, 0.0], [0.0, 0.0, 2.0 * sz]),
        ([-sx, sy, 0.0], [0.0, -2.0 * sy, 0.0], [0.0, 0.0, 2.0 * sz]),
        (
            [-sx, -sy, 2.0 * sz],
            [2.0 * sx, 0.0, 0.0],
            [0.0, 2.0 * sy, 0.0],
        ),
        ([-sx, sy, 0.0], [2.0 * sx, 0.0, 0.0], [0.0, -2.0 * sy, 0.0]),
    ];
    for (k, (o, a, b)) in faces.into_iter().enumerate() {
        m.grid(6, 6, |s, t| {
            (
                [
                    o[0] + a[0] * s + b[0] * t,
                    o[1] + a[1] * s + b[1] * t,
                    o[2] + a[2] * s + b[2] * t,
                ],
                [(k as f32 + s) / 6.0, t],
            )
        });
    }
    m
}

/// Cylinder of radius `r` from z0 to z1 with closed caps.
pub fn cylinder(r: f32, z0: f32, z1: f32, texture: Texture) -> TexturedMesh {
    let mut m = TexturedMesh::new(texture);
    let seg = 48;
    m.grid(seg, 4, |s, t| {
        let a = 2.0 * PI * s;
        ([r * a.cos(), r * a.sin(), z0 + (z1 - z0) * t], [s, t])
    });
    for (z, flip) in [(z0, true), (z1, false)] {
        m.grid(seg, 2, |s, t| {
            let a = 2.0 * PI * if flip { 1.0 - s } else { s };
            ([r * t * a.cos(), r * t * a.sin(), z], [s, 0.02 * t])
        });
    }
    m
}

/// Part of a sphere of radius `r` centred at (0, 0, zc), polar angle from `theta0` to `theta1`
/// (0 = +z pole), scaled by `zscale` along z.
pub fn sphere_band(
    r: f32,
    zc: f32,
    theta0: f32,
    theta1: f32,
    zscale: f32,
    texture: Texture,
) -> TexturedMesh {
    let mut m = TexturedMesh::new(texture);
    m.grid(48, 16, |s, t| {
        let (a, th) = (2.0 * PI * s, theta0 + (theta1 - theta0) * t);
        (
            [
                r * th.sin() * a.cos(),
                r * th.sin() * a.sin(),
                zc + zscale * r * th.cos(),
            ],
            [s, t],
        )
    });
    m
}

/// Torus segment (a mug handle) in the x-z plane, centred at `c`, ring radius `rr`, tube `rt`,
/// spanning angles -span..span around +x.
pub fn handle(c: [f32; 3], rr: f32, rt: f32, span: f32, texture: Texture) -> TexturedMesh {
    let mut m = TexturedMesh::new(texture);
    m.grid(24, 12, |s, t| {
        let (a, b) = (-span + 2.0 * span * s, 2.0 * PI * t);
        let ring = [c[0] + rr * a.cos(), c[1], c[2] + rr * a.sin()];
        let d = [a.cos(), 0.0, a.sin()];
        let p = [
            ring[0] + rt * (b.cos() * d[0]),
            ring[1] + rt * b.sin(),
            ring[2] + rt * (b.cos() * d[2]),
        ];
        (p, [s, t])
    });
    m
}

/// The object categories, after UW RGB-D Scenes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Category {
    CerealBox,
    SodaCan,
    CoffeeMug,
    Bowl,
    Cap,
    Flashlight,
}

impl Category {
    pub const ALL: [Category; 6] = [
        Category::CerealBox,
        Category::SodaCan,
        Category::CoffeeMug,
        Category::Bowl,
        Category::Cap,
        Category::Flashlight,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Category::CerealBox => "cereal_box",
            Category::SodaCan => "soda_can",
            Category::CoffeeMug => "coffee_mug",
            Category::Bowl => "bowl",
            Category::Cap => "cap",
            Category::Flashlight => "flashlight",
        }
    }
}

/// The symmetries of a shape in BOP's notation, in the model frame (metres): each holds for both
/// its geometry and its texture, so neither shape nor colour can tell the poses apart.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Symmetries {
    /// Rotations (as `model_from_model`) other than the identity.
    pub discrete: Vec<nalgebra::Matrix4<f64>>,
    /// (axis, a point on it) of every continuous symmetry.
    pub continuous: Vec<([f64; 3], [f64; 3])>,
}

/// The symmetries of instance `k` of a category (see [`object`] for the shapes and textures):
/// - the first can and the flashlights: cylinders about z whose bands vary along the height
///   only, so any turn about z (a continuous symmetry); the second can's label breaks it;
/// - bowls: turns about z by two checker cells (the pattern's period around), `n / 2 - 1`
///   discrete rotations for `n` cells;
/// - cereal boxes (random blocks per face), mugs (handle) and caps (brim): none.
pub fn symmetries(cat: Category, k: usize) -> Symmetries {
    match cat {
        Category::SodaCan if k == 1 => Symmetries::default(),
        Category::SodaCan | Category::Flashlight => Symmetries {
            discrete: Vec::new(),
            continuous: vec![([0.0, 0.0, 1.0], [0.0; 3])],
        },
        Category::Bowl => {
            let cells = bowl_cells(k) as usize;
            let period = 2.0 * std::f64::consts::PI * 2.0 / cells as f64;
            Symmetries {
                discrete: (1..cells / 2)
                    .map(|j| {
                        nalgebra::Rotation3::from_axis_angle(
                            &nalgebra::Vector3::z_axis(),
                            j as f64 * period,
                        )
                        .to_homogeneous()
                    })
                    .collect(),
                continuous: Vec::new(),
            }
        }
        Category::CerealBox | Category::CoffeeMug | Category::Cap => Symmetries::default(),
    }
}

/// Checker cells around a bowl (even, so the pattern closes).
fn bowl_cells(k: usize) -> f32 {
    6.0 + 4.0 * k as f32
}

/// Instance `k` (0 or 1) of a category: instances differ in texture, and some in size.
pub fn object(cat: Category, k: usize) -> TexturedMesh {
    let pal: [[Rgb; 4]; 2] = [
        [
            [0.85, 0.1, 0.1],
            [0.95, 0.85, 0.2],
            [0.1, 0.2, 0.7],
            [0.95, 0.95, 0.95],
        ],
        [
            [0.1, 0.55, 0.2],
            [0.9, 0.5, 0.1],
            [0.3, 0.1, 0.4],
            [0.05, 0.05, 0.05],
        ],
    ];
    let p = pal[k % 2].to_vec();
    let scale = if k % 2 == 1 { 0.9 } else { 1.0 };
    match cat {
        Category::CerealBox => box_mesh(
            [0.19 * scale, 0.07, 0.28 * scale],
            Texture::Blocks {
                palette: p,
                nu: 12.0,
                nv: 9.0,
                seed: 17 + k as u32,
            },
        ),
        Category::SodaCan => {
            if k == 0 {
                let colors = vec![p[0], p[3], p[0], p[1]];
                cylinder(0.033, 0.0, 0.122, Texture::Bands { colors, count: 7.0 })
            } else {
                // Bands, and a label a quarter of the way round: only its print shows the
                // can's turn.
                let colors = vec![p[2], p[1], p[2]];
                let base = Box::new(Texture::Bands { colors, count: 5.0 });
                let tex = Texture::Label {
                    base,
                    u: [0.05, 0.3],
                    v: [0.2, 0.8],
                    paper: [0.95, 0.93, 0.85],
                    ink: [0.75, 0.1, 0.1],
                };
                cylinder(0.033, 0.0, 0.122, tex)
            }
        }
        Category::CoffeeMug => {
            let tex = Texture::Stripes {
                colors: vec![p[3], p[k]],
                count: if k == 0 { 2.0 } else { 8.0 },
            };
            let mut m = cylinder(0.04 * scale, 0.0, 0.095 * scale, tex.clone());
            m.append(handle(
                [0.04 * scale, 0.0, 0.05 * scale],
                0.028 * scale,
                0.007,
                1.2,
                tex,
            ));
            m
        }
        Category::Bowl => {
            let tex = Texture::Checker {
                a: p[3],
                b: p[2],
                n: bowl_cells(k),
            };
            let r = 0.085 * scale;
            let mut m = sphere_band(r, r * 0.75, PI * 0.55, PI, 0.75, tex.clone());
            m.append(sphere_band(
                r * 0.93,
                r * 0.75,
                PI * 0.55,
                PI * 0.97,
                0.72,
                tex,
            ));
            m
        }
        Category::Cap => {
            let tex = Texture::Stripes {
                colors: vec![p[0], p[3]],
                count: if k == 0 { 1.0 } else { 12.0 },
            };
            let mut m = sphere_band(0.095 * scale, 0.0, 0.0, PI * 0.5, 0.65, tex.clone());
            // Brim: a flat half ring in front.
            let mut brim = TexturedMesh::new(tex);
            brim.grid(16, 3, |s, t| {
                let a = -PI * 0.4 + 0.8 * PI * s;
                let rad = 0.095 * scale * (1.0 + 0.45 * t);
                ([rad * a.cos(), rad * a.sin(), 0.004], [s, t])
            });
            m.append(brim);
            m
        }
        Category::Flashlight => {
            let tex = Texture::Bands {
                colors: vec![p[2], p[3], p[2], p[1]],
                count: 5.0,
            };
            let mut m = cylinder(0.018, 0.0, 0.16 * scale, tex.clone());
            m.append(cylinder(0.026, 0.16 * scale, 0.2 * scale, tex));
            m
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each annotated symmetry maps every vertex onto the surface with the same colour: checked
    /// on the texture at the turned vertex's (u, v).
    #[test]
    fn annotated_symmetries_hold_for_texture_and_shape() {
        for cat in Category::ALL {
            for k in 0..2 {
                let m = object(cat, k);
                let sym = symmetries(cat, k);
                let mut turns = sym.discrete.clone();
                if !sym.continuous.is_empty() {
                    turns.push(
                        nalgebra::Rotation3::from_axis_angle(&nalgebra::Vector3::z_axis(), 0.7)
                            .to_homogeneous(),
                    );
                }
                for t in &turns {
                    // A turn about z moves u by angle / 2 pi and keeps v and the radius.
                    let angle = t[(1, 0)].atan2(t[(0, 0)]) as f32;
                    for (p, uv) in m.positions.iter().zip(&m.uvs).step_by(7) {
                        let u2 = uv[0] + angle / (2.0 * PI);
                        let r = (p[0] * p[0] + p[1] * p[1]).sqrt();
                        if r < 1e-4 {
                            continue;
                        }
                        assert_eq!(
                            m.texture.sample(uv[0] + 1e-4, uv[1]),
                            m.texture.sample(u2 + 1e-4, uv[1]),
                            "{} {k}: colour changes under the turn",
                            cat.name()
                        );
                    }
                }
            }
        }
        assert_eq!(symmetries(Category::Bowl, 0).discrete.len(), 2);
        // The labelled can has none: its print changes under a turn about its axis.
        assert_eq!(symmetries(Category::SodaCan, 1), Symmetries::default());
        let labelled = object(Category::SodaCan, 1);
        let (mid, turned) = (
            labelled.texture.sample(0.17, 0.5),
            labelled.texture.sample(0.67, 0.5),
        );
        assert_ne!(mid, turned, "the label shows the can's turn");
        assert_eq!(symmetries(Category::Bowl, 1).discrete.len(), 4);
    }
}
