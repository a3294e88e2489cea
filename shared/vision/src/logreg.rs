//! Multinomial logistic regression with L2, trained by L-BFGS, on standardized features.
//!
//! Objective (scikit-learn's `LogisticRegression(C)` divided by `C * N`, so the same
//! minimizer): `(1/N) sum_i CE(softmax(W x_i + b), y_i) + 1/(2 C N) ||W||^2`, the intercept
//! not penalized. Deterministic: sums run over fixed chunks of samples and are added in
//! chunk order, so the result does not depend on the thread count.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Samples per parallel chunk (fixed, so sums do not depend on the thread count).
const CHUNK: usize = 64;

/// Training settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LogRegParams {
    /// Inverse regularization strength, as in scikit-learn (default 1.0).
    pub c: f64,
    /// L-BFGS iterations at most (default 1000).
    pub max_iter: usize,
    /// Stop when the largest absolute gradient entry is below this (default 1e-9: at 1e-6
    /// the unpenalized intercepts are still ~0.03 from the optimum on 1000-dim features).
    pub gtol: f64,
    /// L-BFGS memory (default 10).
    pub history: usize,
}

impl Default for LogRegParams {
    fn default() -> Self {
        LogRegParams {
            c: 1.0,
            max_iter: 1000,
            gtol: 1e-9,
            history: 10,
        }
    }
}

/// Why training could not start.
#[derive(Debug, Error, PartialEq)]
pub enum FitError {
    /// No samples, or features/labels of inconsistent length.
    #[error("bad training data: {0}")]
    Data(String),
    /// A parameter is out of range.
    #[error("bad parameter: {0}")]
    Params(String),
}

/// Per-feature mean and scale: `(x - mean) / scale`, scale 1 where a feature is constant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Standardizer {
    pub mean: Vec<f32>,
    pub scale: Vec<f32>,
}

impl Standardizer {
    /// Fits on `rows` of length `dim` stored back to back.
    pub fn fit(x: &[f32], dim: usize) -> Standardizer {
        let n = (x.len() / dim).max(1) as f64;
        let mut mean = vec![0f64; dim];
        let mut sq = vec![0f64; dim];
        for row in x.chunks_exact(dim) {
            for ((m, s), v) in mean.iter_mut().zip(&mut sq).zip(row) {
                *m += *v as f64;
                *s += (*v as f64) * (*v as f64);
            }
        }
        let mut scale = vec![1f32; dim];
        for j in 0..dim {
            mean[j] /= n;
            let var = (sq[j] / n - mean[j] * mean[j]).max(0.0);
            if var > 1e-24 {
                scale[j] = var.sqrt() as f32;
            }
        }
        Standardizer {
            mean: mean.into_iter().map(|m| m as f32).collect(),
            scale,
        }
    }

    pub fn apply(&self, row: &[f32]) -> Vec<f32> {
        row.iter()
            .zip(&self.mean)
            .zip(&self.scale)
            .map(|((v, m), s)| (v - m) / s)
            .collect()
    }
}

/// A trained model: `classes` rows of `dim` weights, and one intercept per class.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogisticRegression {
    pub classes: usize,
    pub dim: usize,
    pub weights: Vec<f64>,
    pub bias: Vec<f64>,
}

/// Why training stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stop {
    /// The gradient fell below `gtol`.
    Gradient,
    /// The objective no longer decreases at machine precision.
    NoProgress,
    /// `max_iter` reached.
    MaxIter,
}

/// How training ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitReport {
    pub iterations: usize,
    pub objective: f64,
    /// Largest absolute gradient entry at the end.
    pub gradient_max: f64,
    pub stop: Stop,
    /// Stopped at a minimum (gradient small, or no further decrease possible).
    pub converged: bool,
}

impl LogisticRegression {
    /// Class probabilities of one (standardized) feature row.
    pub fn predict_proba(&self, x: &[f32]) -> Vec<f64> {
        let mut z: Vec<f64> = (0..self.classes)
            .map(|k| {
                let w = &self.weights[k * self.dim..(k + 1) * self.dim];
                self.bias[k] + w.iter().zip(x).map(|(a, b)| a * *b as f64).sum::<f64>()
            })
            .collect();
        softmax_in_place(&mut z);
        z
    }
}

fn softmax_in_place(z: &mut [f64]) -> f64 {
    let max = z.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let mut sum = 0.0;
    for v in z.iter_mut() {
        *v = (*v - max).exp();
        sum += *v;
    }
    for v in z.iter_mut() {
        *v /= sum;
    }
    max + sum.ln() // log-sum-exp
}

struct Problem<'a> {
    x: &'a [f32],
    y: &'a [usize],
    dim: usize,
    classes: usize,
    lambda: f64,
}

impl Problem<'_> {
    /// Objective and gradient at `theta` = [W row-major, b].
    fn eval(&self, theta: &[f64]) -> (f64, Vec<f64>) {
        let (d, k) = (self.dim, self.classes);
        let n = self.y.len();
        let w = &theta[..k * d];
        let b = &theta[k * d..];
        let partial: Vec<(f64, Vec<f64>)> = self
            .y
            .par_chunks(CHUNK)
            .enumerate()
            .map(|(c, ys)| {
                let mut grad = vec![0f64; theta.len()];
                let mut loss = 0.0;
                let mut z = vec![0f64; k];
                for (i, &yi) in ys.iter().enumerate() {
                    let row = &self.x[(c * CHUNK + i) * d..(c * CHUNK + i + 1) * d];
                    for (cls, zc) in z.iter_mut().enumerate() {
                        let wr = &w[cls * d..(cls + 1) * d];
                        *zc = b[cls] + wr.iter().zip(row).map(|(a, v)| a * *v as f64).sum::<f64>();
                    }
                    let zy = z[yi];
                    loss += softmax_in_place(&mut z) - zy;
                    z[yi] -= 1.0; // now p - onehot
                    for (cls, r) in z.iter().enumerate() {
                        let g = &mut grad[cls * d..(cls + 1) * d];
                        for (gj, v) in g.iter_mut().zip(row) {
                            *gj += r * *v as f64;
                        }
                        grad[k * d + cls] += r;
                    }
                }
                (loss, grad)
            })
            .collect();
        let mut loss = 0.0;
        let mut grad = vec![0f64; theta.len()];
        for (l, g) in partial {
            loss += l;
            for (a, b) in grad.iter_mut().zip(g) {
                *a += b;
            }
        }
        let inv_n = 1.0 / n as f64;
        loss *= inv_n;
        grad.iter_mut().for_each(|g| *g *= inv_n);
        let mut reg = 0.0;
        for (j, wj) in w.iter().enumerate() {
            reg += wj * wj;
            grad[j] += self.lambda * wj;
        }
        (loss + 0.5 * self.lambda * reg, grad)
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Trains on standardized rows `x` (`y.len()` rows of `dim`), labels in `0..classes`.
pub fn fit(
    x: &[f32],
    y: &[usize],
    dim: usize,
    classes: usize,
    params: &LogRegParams,
) -> Result<(LogisticRegression, FitReport), FitError> {
    if y.is_empty() || dim == 0 || x.len() != y.len() * dim {
        return Err(FitError::Data(format!(
            "{} labels, {} values, dimension {dim}",
            y.len(),
            x.len()
        )));
    }
    if let Some(bad) = y.iter().find(|&&c| c >= classes) {
        return Err(FitError::Data(format!("label {bad} >= {classes} classes")));
    }
    if !(params.c.is_finite() && params.c > 0.0) {
        return Err(FitError::Params(format!(
            "C = {} must be positive",
            params.c
        )));
    }
    if params.history == 0 {
        return Err(FitError::Params("history must be at least 1".into()));
    }
    let problem = Problem {
        x,
        y,
        dim,
        classes,
        lambda: 1.0 / (params.c * y.len() as f64),
    };
    let mut theta = vec![0f64; classes * dim + classes];
    let (mut f, mut g) = problem.eval(&theta);
    let mut s_hist: Vec<Vec<f64>> = Vec::new();
    let mut y_hist: Vec<Vec<f64>> = Vec::new();
    let gmax = |g: &[f64]| g.iter().fold(0f64, |m, v| m.max(v.abs()));
    let mut iterations = 0;
    let mut stop = Stop::MaxIter;
    loop {
        if gmax(&g) <= params.gtol {
            stop = Stop::Gradient;
            break;
        }
        if iterations == params.max_iter {
            break;
        }
        iterations += 1;
        // Two-loop recursion: direction = -H g.
        let mut q = g.clone();
        let mut alphas = Vec::with_capacity(s_hist.len());
        for (s, yv) in s_hist.iter().zip(&y_hist).rev() {
            let a = dot(s, &q) / dot(yv, s);
            q.iter_mut().zip(yv).for_each(|(qi, yi)| *qi -= a * yi);
            alphas.push(a);
        }
        let gamma = match (s_hist.last(), y_hist.last()) {
            (Some(s), Some(yv)) => dot(s, yv) / dot(yv, yv),
            _ => 1.0 / gmax(&g).max(1e-12), // first step: unit length along -g (max norm)
        };
        q.iter_mut().for_each(|v| *v *= gamma);
        for ((s, yv), a) in s_hist.iter().zip(&y_hist).zip(alphas.into_iter().rev()) {
            let beta = dot(yv, &q) / dot(yv, s);
            q.iter_mut()
                .zip(s)
                .for_each(|(qi, si)| *qi += (a - beta) * si);
        }
        let mut dir: Vec<f64> = q.iter().map(|v| -v).collect();
        let mut slope = dot(&g, &dir);
        if slope >= 0.0 {
            // Not a descent direction (numerical trouble): restart from steepest descent.
            s_hist.clear();
            y_hist.clear();
            let scale = 1.0 / gmax(&g).max(1e-12);
            dir = g.iter().map(|v| -v * scale).collect();
            slope = dot(&g, &dir);
        }
        // Backtracking line search with the Armijo condition.
        let mut step = 1.0;
        let mut accepted = None;
        for _ in 0..60 {
            let trial: Vec<f64> = theta.iter().zip(&dir).map(|(t, d)| t + step * d).collect();
            let (ft, gt) = problem.eval(&trial);
            if ft <= f + 1e-4 * step * slope {
                accepted = Some((trial, ft, gt));
                break;
            }
            step *= 0.5;
        }
        let Some((next, fn_, gn)) = accepted else {
            stop = Stop::NoProgress;
            break;
        };
        let s: Vec<f64> = next.iter().zip(&theta).map(|(a, b)| a - b).collect();
        let yv: Vec<f64> = gn.iter().zip(&g).map(|(a, b)| a - b).collect();
        if dot(&s, &yv) > 1e-12 * dot(&yv, &yv).max(1e-300) {
            if s_hist.len() == params.history {
                s_hist.remove(0);
                y_hist.remove(0);
            }
            s_hist.push(s);
            y_hist.push(yv);
        }
        let done = (f - fn_).abs() <= 1e-15 * f.abs().max(1.0);
        theta = next;
        f = fn_;
        g = gn;
        if done {
            stop = Stop::NoProgress;
            break;
        }
    }
    let bias = theta.split_off(classes * dim);
    let gradient_max = gmax(&g);
    Ok((
        LogisticRegression {
            classes,
            dim,
            weights: theta,
            bias,
        },
        FitReport {
            iterations,
            objective: f,
            gradient_max,
            stop,
            converged: stop != Stop::MaxIter,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn blobs(
        n_per: usize,
        classes: usize,
        dim: usize,
        spread: f32,
        seed: u64,
    ) -> (Vec<f32>, Vec<usize>) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let centres: Vec<Vec<f32>> = (0..classes)
            .map(|_| (0..dim).map(|_| rng.random_range(-3.0..3.0)).collect())
            .collect();
        let (mut x, mut y) = (Vec::new(), Vec::new());
        for i in 0..n_per * classes {
            let c = i % classes;
            x.extend(
                centres[c]
                    .iter()
                    .map(|m| m + spread * rng.random_range(-1.0f32..1.0)),
            );
            y.push(c);
        }
        (x, y)
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let (x, y) = blobs(20, 3, 4, 2.0, 1);
        let p = Problem {
            x: &x,
            y: &y,
            dim: 4,
            classes: 3,
            lambda: 0.05,
        };
        let theta: Vec<f64> = (0..15).map(|i| 0.1 * (i as f64 - 7.0)).collect();
        let (_, g) = p.eval(&theta);
        for j in 0..theta.len() {
            let h = 1e-6;
            let mut a = theta.clone();
            let mut b = theta.clone();
            a[j] += h;
            b[j] -= h;
            let numeric = (p.eval(&a).0 - p.eval(&b).0) / (2.0 * h);
            assert!(
                (numeric - g[j]).abs() < 1e-6,
                "entry {j}: {numeric} vs {}",
                g[j]
            );
        }
    }

    #[test]
    fn converges_to_a_stationary_point_and_separates_blobs() {
        let (x, y) = blobs(30, 4, 6, 1.0, 2);
        let (model, report) = fit(&x, &y, 6, 4, &LogRegParams::default()).unwrap();
        assert!(report.converged, "{report:?}");
        let correct = y
            .iter()
            .enumerate()
            .filter(|(i, &c)| {
                let p = model.predict_proba(&x[i * 6..(i + 1) * 6]);
                p.iter()
                    .enumerate()
                    .max_by(|a, b| a.1.total_cmp(b.1))
                    .unwrap()
                    .0
                    == c
            })
            .count();
        assert_eq!(correct, y.len());
    }

    #[test]
    fn stronger_regularization_shrinks_weights() {
        let (x, y) = blobs(30, 3, 5, 1.5, 3);
        let norm = |c: f64| {
            let params = LogRegParams {
                c,
                ..Default::default()
            };
            let (m, _) = fit(&x, &y, 5, 3, &params).unwrap();
            m.weights.iter().map(|w| w * w).sum::<f64>()
        };
        assert!(norm(0.01) < norm(1.0));
    }

    #[test]
    fn same_result_for_any_thread_count() {
        let (x, y) = blobs(100, 3, 8, 2.0, 4);
        let run = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| fit(&x, &y, 8, 3, &LogRegParams::default()).unwrap().0)
        };
        assert_eq!(run(1), run(2));
    }

    #[test]
    fn bad_inputs_are_errors() {
        assert!(fit(&[], &[], 3, 2, &LogRegParams::default()).is_err());
        assert!(fit(&[1.0, 2.0], &[2], 2, 2, &LogRegParams::default()).is_err());
        let bad_c = LogRegParams {
            c: 0.0,
            ..Default::default()
        };
        assert!(fit(&[1.0, 2.0], &[0], 2, 2, &bad_c).is_err());
    }

    #[test]
    fn standardizer_centres_and_scales() {
        let x = [1.0, 5.0, 3.0, 5.0];
        let s = Standardizer::fit(&x, 2);
        assert_eq!(s.mean, vec![2.0, 5.0]);
        assert_eq!(s.scale, vec![1.0, 1.0]); // constant feature keeps scale 1
        assert_eq!(s.apply(&[3.0, 5.0]), vec![1.0, 0.0]);
    }
}
