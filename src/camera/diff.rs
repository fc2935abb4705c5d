//! The Scaramuzza projection written once over any real scalar, so the least-squares core
//! can differentiate it automatically.
//!
//! Parameter vector `intr = [cu, cv, c, d, e, α0, α2, α3, …]` with `a_k = α_k / S^k`,
//! `S = POLY_SCALE` pixels (keeps the columns of the Jacobian at similar sizes).

use nalgebra::{DVector, RealField};

use crate::camera::Scaramuzza;

/// Radius scale of the polynomial coefficients in `intr`, pixels.
pub const POLY_SCALE: f64 = 100.0;
/// Index of `α0` in `intr`.
pub const POLY_START: usize = 5;

/// `intr` of a camera.
pub fn intr_of(cam: &Scaramuzza) -> Vec<f64> {
    let mut v = vec![
        cam.centre[0],
        cam.centre[1],
        cam.stretch[0],
        cam.stretch[1],
        cam.stretch[2],
    ];
    v.push(cam.poly[0]);
    v.extend(
        cam.poly
            .iter()
            .enumerate()
            .skip(2)
            .map(|(k, a)| a * POLY_SCALE.powi(k as i32)),
    );
    v
}

/// Direct polynomial `[a0, 0, a2, …]` of an `intr` vector.
pub fn poly_of(intr: &[f64]) -> Vec<f64> {
    let mut p = vec![intr[POLY_START], 0.0];
    p.extend(
        intr[POLY_START + 1..]
            .iter()
            .enumerate()
            .map(|(i, al)| al / POLY_SCALE.powi(i as i32 + 2)),
    );
    p
}

fn val<T: RealField>(x: &T) -> f64 {
    x.to_subset_unchecked()
}

fn c<T: RealField>(x: f64) -> T {
    T::from_f64(x).expect("f64 converts")
}

/// `f(ρ)` and `f'(ρ)` for `α` (ascending, skipping `α1`), generic.
fn f_and_df<T: RealField>(alpha: &[T], rho: &T) -> (T, T) {
    let x = rho.clone() / c::<T>(POLY_SCALE);
    let mut f = alpha[0].clone();
    let mut df = T::zero();
    let mut xp = x.clone(); // x^(k-1) for exponent k = i + 1
    for (i, a) in alpha.iter().enumerate().skip(1) {
        let k = (i + 1) as f64;
        df += a.clone() * c::<T>(k / POLY_SCALE) * xp.clone();
        f += a.clone() * xp.clone() * x.clone();
        xp *= x.clone();
    }
    (f, df)
}

fn f_and_df_f64(alpha: &[f64], rho: f64) -> (f64, f64) {
    let x = rho / POLY_SCALE;
    let mut f = alpha[0];
    let mut df = 0.0;
    for (i, a) in alpha.iter().enumerate().skip(1) {
        let k = (i + 1) as i32;
        f += a * x.powi(k);
        df += a * k as f64 * x.powi(k - 1) / POLY_SCALE;
    }
    (f, df)
}

/// Smallest positive root of `f(ρ) r − z ρ` on `(0, rho_lim]`, in f64.
pub fn root_f64(alpha: &[f64], r: f64, z: f64, rho_lim: f64) -> Option<f64> {
    let g = |rho: f64| f_and_df_f64(alpha, rho).0 * r - z * rho;
    let steps = 64;
    let h = rho_lim / steps as f64;
    let mut lo = 0.0;
    if g(0.0) <= 0.0 {
        return None;
    }
    let mut hi = None;
    for i in 1..=steps {
        let x = h * i as f64;
        let gx = g(x);
        if gx <= 0.0 {
            hi = Some(x);
            break;
        }
        lo = x;
    }
    let mut hi = hi?;
    let mut rho = 0.5 * (lo + hi);
    for _ in 0..80 {
        let (f, df) = f_and_df_f64(alpha, rho);
        let gr = f * r - z * rho;
        if gr > 0.0 {
            lo = rho;
        } else {
            hi = rho;
        }
        let d = df * r - z;
        let mut next = rho - gr / d;
        if !(next > lo && next < hi) {
            next = 0.5 * (lo + hi);
        }
        if (next - rho).abs() < 1e-13 * rho_lim {
            return Some(next);
        }
        rho = next;
    }
    Some(rho)
}

/// Rotate `p` by the rotation vector `w` (Rodrigues), generic.
pub fn rotate<T: RealField>(w: [T; 3], p: [T; 3]) -> [T; 3] {
    let th2 =
        w[0].clone() * w[0].clone() + w[1].clone() * w[1].clone() + w[2].clone() * w[2].clone();
    let cross = [
        w[1].clone() * p[2].clone() - w[2].clone() * p[1].clone(),
        w[2].clone() * p[0].clone() - w[0].clone() * p[2].clone(),
        w[0].clone() * p[1].clone() - w[1].clone() * p[0].clone(),
    ];
    let dot =
        w[0].clone() * p[0].clone() + w[1].clone() * p[1].clone() + w[2].clone() * p[2].clone();
    let (a, b) = if val(&th2) < 1e-16 {
        // sin θ / θ and (1 − cos θ) / θ² to second order.
        (
            T::one() - th2.clone() / c(6.0),
            c::<T>(0.5) - th2.clone() / c(24.0),
        )
    } else {
        let th = th2.clone().sqrt();
        (
            th.clone().sin() / th.clone(),
            (T::one() - th.clone().cos()) / th2.clone(),
        )
    };
    let ct = T::one() - th2.clone() * b.clone(); // cos θ = 1 − θ² (1 − cos θ)/θ²
    std::array::from_fn(|i| {
        p[i].clone() * ct.clone()
            + cross[i].clone() * a.clone()
            + w[i].clone() * dot.clone() * b.clone()
    })
}

/// Pixel of a camera-frame point under `intr`, generic; `None` where `f(ρ) r = z ρ` has no
/// root up to `rho_lim`. The root is found in f64 and then one Newton step is taken in `T`,
/// which carries the exact first derivatives through the implicit function.
pub fn project<T: RealField>(intr: &[T], p: &[T; 3], rho_lim: f64) -> Option<[T; 2]> {
    let alpha = &intr[POLY_START..];
    let r_t = (p[0].clone() * p[0].clone() + p[1].clone() * p[1].clone()).sqrt();
    let r = val(&r_t);
    let z = val(&p[2]);
    if r < 1e-12 * z.abs().max(1e-300) {
        return (z > 0.0).then(|| [intr[0].clone(), intr[1].clone()]);
    }
    let alpha_f: Vec<f64> = alpha.iter().map(val).collect();
    let rho0 = root_f64(&alpha_f, r, z, rho_lim)?;
    let rho0_t: T = c(rho0);
    let (f, df) = f_and_df(alpha, &rho0_t);
    let g = f * r_t.clone() - p[2].clone() * rho0_t.clone();
    let dg = df * r_t.clone() - p[2].clone();
    let rho = rho0_t - g / dg;
    let sx = rho.clone() * p[0].clone() / r_t.clone();
    let sy = rho * p[1].clone() / r_t;
    Some([
        intr[2].clone() * sx.clone() + intr[3].clone() * sy.clone() + intr[0].clone(),
        intr[4].clone() * sx + sy + intr[1].clone(),
    ])
}

/// `project` for f64 intrinsics given as a slice.
pub fn project_f64(intr: &[f64], p: [f64; 3], rho_lim: f64) -> Option<[f64; 2]> {
    project::<f64>(intr, &p, rho_lim)
}

/// Convert a parameter slice to a `DVector<T>`.
pub fn to_t<T: RealField>(v: &DVector<T>) -> Vec<T> {
    v.iter().cloned().collect()
}

/// `T_camera_from_board · b` for a pose vector `[wx, wy, wz, tx, ty, tz]` (rotation vector,
/// metres), generic.
pub fn transform<T: RealField>(pose: &DVector<T>, b: [f64; 3]) -> [T; 3] {
    let bt: [T; 3] = std::array::from_fn(|i| c(b[i]));
    let w = [pose[0].clone(), pose[1].clone(), pose[2].clone()];
    let mut p = rotate(w, bt);
    for (i, pi) in p.iter_mut().enumerate() {
        *pi += pose[3 + i].clone();
    }
    p
}

/// Pinhole projection with OpenCV distortion, generic: `k = [fx, fy, cx, cy, k1, k2, p1, p2, k3]`.
pub fn pinhole_project<T: RealField>(k: &[T], p: &[T; 3]) -> Option<[T; 2]> {
    if val(&p[2]) <= 0.0 {
        return None;
    }
    let x = p[0].clone() / p[2].clone();
    let y = p[1].clone() / p[2].clone();
    let r2 = x.clone() * x.clone() + y.clone() * y.clone();
    let radial = T::one()
        + r2.clone() * (k[4].clone() + r2.clone() * (k[5].clone() + r2.clone() * k[8].clone()));
    let two: T = c(2.0);
    let xd = x.clone() * radial.clone()
        + two.clone() * k[6].clone() * x.clone() * y.clone()
        + k[7].clone() * (r2.clone() + two.clone() * x.clone() * x.clone());
    let yd = y.clone() * radial
        + k[6].clone() * (r2 + two.clone() * y.clone() * y.clone())
        + two * k[7].clone() * x * y;
    Some([
        k[0].clone() * xd + k[2].clone(),
        k[1].clone() * yd + k[3].clone(),
    ])
}

/// A fixed camera whose projection can be differentiated with respect to the point.
#[derive(Debug, Clone)]
pub enum DiffCamera {
    /// A Scaramuzza model as its packed parameters and the largest radius it images.
    Scaramuzza {
        /// The packed intrinsics (centre, stretch, polynomial).
        intr: Vec<f64>,
        /// The largest image radius the model images, pixels.
        rho_lim: f64,
    },
    /// A pinhole model as its row-major camera matrix `K`.
    Pinhole {
        /// Row-major `K`.
        k: [f64; 9],
    },
}

impl DiffCamera {
    /// The differentiable form of a camera.
    pub fn of(cam: &crate::camera::Camera) -> Self {
        match cam {
            crate::camera::Camera::Scaramuzza(s) => DiffCamera::Scaramuzza {
                intr: intr_of(s),
                rho_lim: 1.5 * (s.width as f64).hypot(s.height as f64),
            },
            crate::camera::Camera::Pinhole(p) => DiffCamera::Pinhole {
                k: [
                    p.focal[0],
                    p.focal[1],
                    p.principal[0],
                    p.principal[1],
                    p.dist[0],
                    p.dist[1],
                    p.dist[2],
                    p.dist[3],
                    p.dist[4],
                ],
            },
        }
    }

    /// Pixel of a camera-frame point.
    pub fn project<T: RealField>(&self, p: &[T; 3]) -> Option<[T; 2]> {
        match self {
            DiffCamera::Scaramuzza { intr, rho_lim } => {
                let it: Vec<T> = intr.iter().map(|x| c(*x)).collect();
                project(&it, p, *rho_lim)
            }
            DiffCamera::Pinhole { k } => {
                let kt: Vec<T> = k.iter().map(|x| c(*x)).collect();
                pinhole_project(&kt, p)
            }
        }
    }
}

/// Residual `projected − observed`, or a large constant where the point is not imaged.
pub fn pixel_residual<T: RealField>(px: Option<[T; 2]>, observed: [f64; 2]) -> DVector<T> {
    match px {
        Some([u, v]) => DVector::from_vec(vec![u - c::<T>(observed[0]), v - c::<T>(observed[1])]),
        None => DVector::from_vec(vec![c(1e3), c(1e3)]),
    }
}
