//! An object's footprint on the table (the convex hull of its vertices seen from above) and the
//! gap between two footprints, for scenes whose objects stand against each other.

/// A convex polygon, counter-clockwise, in table coordinates (metres).
#[derive(Debug, Clone, PartialEq)]
pub struct Footprint(Vec<[f64; 2]>);

impl Footprint {
    /// The convex hull of `points` (Andrew's monotone chain); at least one point.
    pub fn hull(points: impl IntoIterator<Item = [f64; 2]>) -> Footprint {
        let mut p: Vec<[f64; 2]> = points.into_iter().collect();
        p.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
        p.dedup();
        if p.len() < 3 {
            return Footprint(p);
        }
        let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
            (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
        };
        let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * p.len());
        for pass in [false, true] {
            let start = hull.len();
            let points: Box<dyn Iterator<Item = &[f64; 2]>> = if pass {
                Box::new(p.iter().rev())
            } else {
                Box::new(p.iter())
            };
            for &q in points {
                while hull.len() >= start + 2
                    && cross(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 0.0
                {
                    hull.pop();
                }
                hull.push(q);
            }
            hull.pop();
        }
        Footprint(hull)
    }

    /// This footprint turned by `yaw` (radians, about the table's up axis) and moved by `at`.
    pub fn placed(&self, yaw: f64, at: [f64; 2]) -> Footprint {
        let (s, c) = yaw.sin_cos();
        Footprint(
            self.0
                .iter()
                .map(|&[x, y]| [c * x - s * y + at[0], s * x + c * y + at[1]])
                .collect(),
        )
    }

    /// The shortest distance between the two footprints (metres; 0 when they overlap).
    pub fn gap(&self, o: &Footprint) -> f64 {
        if self.overlaps(o) {
            return 0.0;
        }
        let to_edges = |a: &Footprint, b: &Footprint| {
            a.0.iter()
                .flat_map(|&q| b.edges().map(move |(u, v)| segment_distance(q, u, v)))
                .fold(f64::INFINITY, f64::min)
        };
        to_edges(self, o).min(to_edges(o, self))
    }

    fn edges(&self) -> impl Iterator<Item = ([f64; 2], [f64; 2])> + '_ {
        let n = self.0.len();
        (0..n).map(move |i| (self.0[i], self.0[(i + 1) % n]))
    }

    /// Whether the polygons share area (no separating axis among their edges' normals).
    fn overlaps(&self, o: &Footprint) -> bool {
        let separated_by = |a: &Footprint, b: &Footprint| {
            a.edges().any(|(u, v)| {
                let axis = [v[1] - u[1], u[0] - v[0]];
                let project = |f: &Footprint| {
                    f.0.iter()
                        .map(|q| q[0] * axis[0] + q[1] * axis[1])
                        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), d| {
                            (lo.min(d), hi.max(d))
                        })
                };
                let ((alo, ahi), (blo, bhi)) = (project(a), project(b));
                ahi < blo || bhi < alo
            })
        };
        !self.0.is_empty() && !o.0.is_empty() && !separated_by(self, o) && !separated_by(o, self)
    }
}

fn segment_distance(q: [f64; 2], u: [f64; 2], v: [f64; 2]) -> f64 {
    let d = [v[0] - u[0], v[1] - u[1]];
    let len2 = d[0] * d[0] + d[1] * d[1];
    let t = if len2 > 0.0 {
        (((q[0] - u[0]) * d[0] + (q[1] - u[1]) * d[1]) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    ((q[0] - u[0] - t * d[0]).powi(2) + (q[1] - u[1] - t * d[1]).powi(2)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(half: f64) -> Footprint {
        let mut inside = vec![[0.0, 0.0], [0.1 * half, -0.2 * half]];
        inside.extend([[-half, -half], [half, -half], [half, half], [-half, half]]);
        Footprint::hull(inside)
    }

    #[test]
    fn a_hull_keeps_only_the_corners() {
        assert_eq!(square(1.0).0.len(), 4);
    }

    #[test]
    fn gaps_between_squares() {
        let a = square(0.05);
        assert_eq!(a.gap(&a.placed(0.3, [0.02, 0.0])), 0.0);
        let b = a.placed(0.0, [0.13, 0.0]);
        assert!((a.gap(&b) - 0.03).abs() < 1e-12, "{}", a.gap(&b));
        // Turned 45 degrees, a corner points at the other square's side.
        let c = a.placed(
            std::f64::consts::FRAC_PI_4,
            [0.05 + 0.05 * 2f64.sqrt() + 0.01, 0.0],
        );
        assert!((a.gap(&c) - 0.01).abs() < 1e-9, "{}", a.gap(&c));
    }
}
