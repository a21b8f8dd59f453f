//! Dot products written for instruction-level parallelism: independent accumulators, so the
//! compiler can keep several multiply-adds in flight and vectorise without reassociating. On
//! x86-64 CPUs with AVX2 and FMA (checked at run time) a copy compiled for them is used.

/// Coefficient rows: column 0 is the value, columns 1..=6 its derivatives, column 7 padding.
pub(crate) type Coef8 = [f64; 8];

macro_rules! kernels {
    ($(#[$attr:meta])* $vis:vis mod $name:ident, $madd:expr) => {
        $vis mod $name {
            use super::Coef8;
            $(#[$attr])*
            #[allow(clippy::redundant_closure_call)]
            pub(crate) unsafe fn dot(a: &[f64], b: &[f64]) -> f64 {
                let mut acc = [0.0; 8];
                let n = a.len().min(b.len()) / 8 * 8;
                for (x, y) in a[..n].chunks_exact(8).zip(b[..n].chunks_exact(8)) {
                    for j in 0..8 {
                        acc[j] = $madd(x[j], y[j], acc[j]);
                    }
                }
                let mut tail = 0.0;
                for (x, y) in a[n..].iter().zip(&b[n..]) {
                    tail = $madd(*x, *y, tail);
                }
                acc.iter().sum::<f64>() + tail
            }

            $(#[$attr])*
            #[allow(clippy::redundant_closure_call)]
            pub(crate) unsafe fn dot_f32(a: &[f32], b: &[f64]) -> f64 {
                let mut acc = [0.0; 8];
                let n = a.len().min(b.len()) / 8 * 8;
                for (x, y) in a[..n].chunks_exact(8).zip(b[..n].chunks_exact(8)) {
                    for j in 0..8 {
                        acc[j] = $madd(f64::from(x[j]), y[j], acc[j]);
                    }
                }
                let mut tail = 0.0;
                for (x, y) in a[n..].iter().zip(&b[n..]) {
                    tail = $madd(f64::from(*x), *y, tail);
                }
                acc.iter().sum::<f64>() + tail
            }

            $(#[$attr])*
            #[allow(clippy::redundant_closure_call)]
            pub(crate) unsafe fn dot8(row: &[f64], c: &[Coef8]) -> Coef8 {
                // Four accumulator sets, so consecutive multiply-adds do not wait on each other.
                let mut acc = [[0.0; 8]; 4];
                let n = row.len().min(c.len()) / 4 * 4;
                for (rb, cb) in row[..n].chunks_exact(4).zip(c[..n].chunks_exact(4)) {
                    for k in 0..4 {
                        for j in 0..8 {
                            acc[k][j] = $madd(rb[k], cb[k][j], acc[k][j]);
                        }
                    }
                }
                for (&b, ci) in row[n..].iter().zip(&c[n..]) {
                    for j in 0..8 {
                        acc[0][j] = $madd(b, ci[j], acc[0][j]);
                    }
                }
                std::array::from_fn(|j| (acc[0][j] + acc[1][j]) + (acc[2][j] + acc[3][j]))
            }

            $(#[$attr])*
            #[allow(clippy::redundant_closure_call)]
            pub(crate) unsafe fn dot8_f32(row: &[f32], c: &[Coef8]) -> Coef8 {
                let mut acc = [[0.0; 8]; 4];
                let n = row.len().min(c.len()) / 4 * 4;
                for (rb, cb) in row[..n].chunks_exact(4).zip(c[..n].chunks_exact(4)) {
                    for k in 0..4 {
                        let b = f64::from(rb[k]);
                        for j in 0..8 {
                            acc[k][j] = $madd(b, cb[k][j], acc[k][j]);
                        }
                    }
                }
                for (&b, ci) in row[n..].iter().zip(&c[n..]) {
                    let b = f64::from(b);
                    for j in 0..8 {
                        acc[0][j] = $madd(b, ci[j], acc[0][j]);
                    }
                }
                std::array::from_fn(|j| (acc[0][j] + acc[1][j]) + (acc[2][j] + acc[3][j]))
            }
        }
    };
}

kernels!(mod portable, |a: f64, b: f64, c: f64| a * b + c);
#[cfg(target_arch = "x86_64")]
kernels!(#[target_feature(enable = "avx2,fma")] mod avx2, |a: f64, b: f64, c: f64| a.mul_add(b, c));

#[inline]
fn has_avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

macro_rules! dispatch {
    ($name:ident($($arg:ident: $ty:ty),*) -> $ret:ty) => {
        #[inline]
        pub(crate) fn $name($($arg: $ty),*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            if has_avx2_fma() {
                // SAFETY: the CPU supports the features this copy was compiled for.
                return unsafe { avx2::$name($($arg),*) };
            }
            // SAFETY: the portable copy needs no CPU feature.
            unsafe { portable::$name($($arg),*) }
        }
    };
}

dispatch!(dot(a: &[f64], b: &[f64]) -> f64);
dispatch!(dot_f32(a: &[f32], b: &[f64]) -> f64);
dispatch!(dot8(row: &[f64], c: &[Coef8]) -> Coef8);
dispatch!(dot8_f32(row: &[f32], c: &[Coef8]) -> Coef8);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dots_agree_with_plain_sums() {
        let a: Vec<f64> = (0..137).map(|i| (i as f64 * 0.37).sin()).collect();
        let b: Vec<f64> = (0..137).map(|i| (i as f64 * 0.11).cos()).collect();
        let plain: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        assert!((dot(&a, &b) - plain).abs() < 1e-12);
        let a32: Vec<f32> = a.iter().map(|&x| x as f32).collect();
        let plain32: f64 = a32.iter().zip(&b).map(|(x, y)| f64::from(*x) * y).sum();
        assert!((dot_f32(&a32, &b) - plain32).abs() < 1e-12);
        let c: Vec<Coef8> = b
            .iter()
            .map(|&y| [y, 2.0 * y, 0.0, 0.0, 0.0, 0.0, -y, 0.0])
            .collect();
        let d = dot8(&a, &c);
        assert!((d[0] - plain).abs() < 1e-12 && (d[1] - 2.0 * plain).abs() < 1e-12);
        assert!((d[6] + plain).abs() < 1e-12 && d[7] == 0.0);
        let d = dot8_f32(&a32, &c);
        assert!((d[0] - plain32).abs() < 1e-12);
        // Both copies agree.
        let p = unsafe { portable::dot8(&a, &c) };
        assert!((p[0] - d[0]).abs() < 1e-6);
    }
}
