//! Dot products written for instruction-level parallelism: independent accumulators, so the
//! compiler can keep several multiply-adds in flight (and vectorise) without reassociating.

/// Coefficient rows: column 0 is the value, columns 1..=6 its derivatives, column 7 padding.
pub(crate) type Coef8 = [f64; 8];

#[inline]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0; 8];
    let (ca, ra) = a.split_at(a.len() / 8 * 8);
    let (cb, rb) = b.split_at(ca.len().min(b.len()));
    for (x, y) in ca.chunks_exact(8).zip(cb.chunks_exact(8)) {
        for j in 0..8 {
            acc[j] += x[j] * y[j];
        }
    }
    let mut tail = 0.0;
    for (x, y) in ra.iter().zip(rb) {
        tail += x * y;
    }
    acc.iter().sum::<f64>() + tail
}

#[inline]
pub(crate) fn dot_f32(a: &[f32], b: &[f64]) -> f64 {
    let mut acc = [0.0; 8];
    let (ca, ra) = a.split_at(a.len() / 8 * 8);
    let (cb, rb) = b.split_at(ca.len().min(b.len()));
    for (x, y) in ca.chunks_exact(8).zip(cb.chunks_exact(8)) {
        for j in 0..8 {
            acc[j] += f64::from(x[j]) * y[j];
        }
    }
    let mut tail = 0.0;
    for (x, y) in ra.iter().zip(rb) {
        tail += f64::from(*x) * y;
    }
    acc.iter().sum::<f64>() + tail
}

/// `row . c[:, j]` for the 8 columns of `c` at once.
#[inline]
pub(crate) fn dot8(row: &[f64], c: &[Coef8]) -> Coef8 {
    let mut acc = [0.0; 8];
    for (&b, ci) in row.iter().zip(c) {
        for j in 0..8 {
            acc[j] += b * ci[j];
        }
    }
    acc
}

#[inline]
pub(crate) fn dot8_f32(row: &[f32], c: &[Coef8]) -> Coef8 {
    let mut acc = [0.0; 8];
    for (&b, ci) in row.iter().zip(c) {
        let b = f64::from(b);
        for j in 0..8 {
            acc[j] += b * ci[j];
        }
    }
    acc
}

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
    }
}
