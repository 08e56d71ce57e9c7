//! The per-frame kernels of the robust planar fit: residuals with their histogram, and
//! the Tukey-weighted normal equations. Each has a portable version and an AVX2 + FMA
//! one chosen at run time; tests hold them together (they differ by rounding only).

/// Bins of the residual histogram per pixel of residual (the median's resolution).
pub(super) const MEDIAN_BINS_PER_PX: f32 = 256.0;
/// Bins of the residual histogram (residuals from 4 px on share the last one).
pub(super) const MEDIAN_BINS: usize = 1024;
/// Samples accumulated in `f32` before they are added into the `f64` normal
/// equations.
pub(super) const ACC_BLOCK: usize = 256;

/// `res[n] = speed[n] - phi[n] . model` and the histogram of `|res|` (`hist` has
/// [`MEDIAN_BINS`] bins, added to).
pub(super) fn residuals_into(
    phi: &[[f32; 8]],
    speed: &[f32],
    model: &[f32; 8],
    res: &mut [f32],
    hist: &mut [u32],
) {
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: the CPU has just been checked for AVX2 and FMA, all the function needs.
        #[allow(unsafe_code)]
        unsafe {
            residuals_avx2(phi, speed, model, res, hist)
        };
        return;
    }
    residuals_generic(phi, speed, model, res, hist);
}

#[inline]
fn bin_of(r: f32) -> usize {
    // NaN casts to 0: never in the samples.
    ((r.abs() * MEDIAN_BINS_PER_PX) as usize).min(MEDIAN_BINS - 1)
}

/// The portable [`residuals_into`].
#[allow(clippy::needless_range_loop)] // matrix code reads better indexed
pub(super) fn residuals_generic(
    phi: &[[f32; 8]],
    speed: &[f32],
    model: &[f32; 8],
    res: &mut [f32],
    hist: &mut [u32],
) {
    for ((p, &sv), r) in phi.iter().zip(speed).zip(res.iter_mut()) {
        let mut d = 0.0f32;
        for k in 0..8 {
            d += p[k] * model[k];
        }
        *r = sv - d;
        hist[bin_of(*r)] += 1;
    }
}

/// The upper triangle (and the rest) of `m += sum w phi phi^T` and `b += sum w phi s`
/// over the samples, with the Tukey weight `w = (1 - u^2)^2`, `u = res * inv_c`
/// (samples with `|u| >= 1` or NaN count nothing); `f32` blocks of [`ACC_BLOCK`]
/// samples are added into the `f64` sums.
pub(super) fn normal_equations(
    phi: &[[f32; 8]],
    speed: &[f32],
    res: &[f32],
    inv_c: f32,
    m: &mut [[f64; 8]; 8],
    b: &mut [f64; 8],
) {
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: the CPU has just been checked for AVX2 and FMA, all the function needs.
        #[allow(unsafe_code)]
        unsafe {
            normal_equations_avx2(phi, speed, res, inv_c, m, b)
        };
        return;
    }
    normal_equations_generic(phi, speed, res, inv_c, m, b);
}

fn flush(acc: &mut [[f32; 8]; 8], acc_b: &mut [f32; 8], m: &mut [[f64; 8]; 8], b: &mut [f64; 8]) {
    for ((mr, ar), (bi, ab)) in m
        .iter_mut()
        .zip(acc.iter())
        .zip(b.iter_mut().zip(acc_b.iter()))
    {
        for (mv, &av) in mr.iter_mut().zip(ar) {
            *mv += av as f64;
        }
        *bi += *ab as f64;
    }
    *acc = [[0.0; 8]; 8];
    *acc_b = [0.0; 8];
}

/// The portable [`normal_equations`].
#[allow(clippy::needless_range_loop)] // matrix code reads better indexed
pub(super) fn normal_equations_generic(
    phi: &[[f32; 8]],
    speed: &[f32],
    res: &[f32],
    inv_c: f32,
    m: &mut [[f64; 8]; 8],
    b: &mut [f64; 8],
) {
    let mut acc = [[0.0f32; 8]; 8];
    let mut acc_b = [0.0f32; 8];
    let mut in_block = 0;
    for ((p, &sv), &r) in phi.iter().zip(speed).zip(res) {
        let u = r * inv_c;
        if u.abs() >= 1.0 || u.is_nan() {
            continue;
        }
        let w = (1.0 - u * u) * (1.0 - u * u);
        for i in 0..8 {
            let wi = w * p[i];
            for j in 0..8 {
                acc[i][j] += wi * p[j];
            }
            acc_b[i] += wi * sv;
        }
        in_block += 1;
        if in_block == ACC_BLOCK {
            flush(&mut acc, &mut acc_b, m, b);
            in_block = 0;
        }
    }
    flush(&mut acc, &mut acc_b, m, b);
}

/// Whether the CPU has AVX2 and FMA (cached by the standard library).
#[inline]
pub(super) fn has_avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// [`residuals_into`] eight samples at a time (eight dot products by a horizontal-add
/// tree), the rest as [`residuals_generic`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(unsafe_code)]
fn residuals_avx2(
    phi: &[[f32; 8]],
    speed: &[f32],
    model: &[f32; 8],
    res: &mut [f32],
    hist: &mut [u32],
) {
    use std::arch::x86_64::*;
    let n = phi.len().min(speed.len()).min(res.len());
    let full = n / 8 * 8;
    // SAFETY (every load and store below): `model` holds 8 floats; for a chunk
    // starting at `c < full`, rows `c..c + 8` and entries `c..c + 8` of `phi`,
    // `speed` and `res` exist (`full <= n`).
    let mv = unsafe { _mm256_loadu_ps(model.as_ptr()) };
    let scale = _mm256_set1_ps(MEDIAN_BINS_PER_PX);
    let top = _mm256_set1_ps((MEDIAN_BINS - 1) as f32);
    let abs_mask = _mm256_castsi256_ps(_mm256_set1_epi32(0x7fff_ffff));
    let mut bins = [0i32; 8];
    for c in (0..full).step_by(8) {
        let mut p = [_mm256_setzero_ps(); 8];
        for (k, pk) in p.iter_mut().enumerate() {
            *pk = _mm256_mul_ps(unsafe { _mm256_loadu_ps(phi[c + k].as_ptr()) }, mv);
        }
        let h01 = _mm256_hadd_ps(p[0], p[1]);
        let h23 = _mm256_hadd_ps(p[2], p[3]);
        let h45 = _mm256_hadd_ps(p[4], p[5]);
        let h67 = _mm256_hadd_ps(p[6], p[7]);
        let h0123 = _mm256_hadd_ps(h01, h23);
        let h4567 = _mm256_hadd_ps(h45, h67);
        let dot = _mm256_add_ps(
            _mm256_permute2f128_ps::<0x20>(h0123, h4567),
            _mm256_permute2f128_ps::<0x31>(h0123, h4567),
        );
        let r = _mm256_sub_ps(unsafe { _mm256_loadu_ps(speed.as_ptr().add(c)) }, dot);
        unsafe { _mm256_storeu_ps(res.as_mut_ptr().add(c), r) };
        let a = _mm256_min_ps(_mm256_mul_ps(_mm256_and_ps(r, abs_mask), scale), top);
        unsafe { _mm256_storeu_si256(bins.as_mut_ptr().cast(), _mm256_cvttps_epi32(a)) };
        for &bin in &bins {
            hist[bin as usize] += 1;
        }
    }
    residuals_generic(
        &phi[full..n],
        &speed[full..n],
        model,
        &mut res[full..n],
        hist,
    );
}

/// [`normal_equations`] with a row of the matrix per FMA: row `i` gains
/// `phi_i (w phi)`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(unsafe_code)]
fn normal_equations_avx2(
    phi: &[[f32; 8]],
    speed: &[f32],
    res: &[f32],
    inv_c: f32,
    m: &mut [[f64; 8]; 8],
    b: &mut [f64; 8],
) {
    use std::arch::x86_64::*;
    let n = phi.len().min(speed.len()).min(res.len());
    let mut start = 0;
    while start < n {
        // One block in registers: eight matrix rows and the right-hand side.
        let (mut a0, mut a1, mut a2, mut a3) = (
            _mm256_setzero_ps(),
            _mm256_setzero_ps(),
            _mm256_setzero_ps(),
            _mm256_setzero_ps(),
        );
        let (mut a4, mut a5, mut a6, mut a7) = (
            _mm256_setzero_ps(),
            _mm256_setzero_ps(),
            _mm256_setzero_ps(),
            _mm256_setzero_ps(),
        );
        let mut ab = _mm256_setzero_ps();
        let mut in_block = 0;
        let mut k = start;
        while k < n && in_block < ACC_BLOCK {
            let u = res[k] * inv_c;
            if u.abs() < 1.0 {
                let w = (1.0 - u * u) * (1.0 - u * u);
                let p = &phi[k];
                // SAFETY: `p` holds 8 floats.
                let row = unsafe { _mm256_loadu_ps(p.as_ptr()) };
                let wrow = _mm256_mul_ps(_mm256_set1_ps(w), row);
                a0 = _mm256_fmadd_ps(_mm256_set1_ps(p[0]), wrow, a0);
                a1 = _mm256_fmadd_ps(_mm256_set1_ps(p[1]), wrow, a1);
                a2 = _mm256_fmadd_ps(_mm256_set1_ps(p[2]), wrow, a2);
                a3 = _mm256_fmadd_ps(_mm256_set1_ps(p[3]), wrow, a3);
                a4 = _mm256_fmadd_ps(_mm256_set1_ps(p[4]), wrow, a4);
                a5 = _mm256_fmadd_ps(_mm256_set1_ps(p[5]), wrow, a5);
                a6 = _mm256_fmadd_ps(_mm256_set1_ps(p[6]), wrow, a6);
                a7 = _mm256_fmadd_ps(_mm256_set1_ps(p[7]), wrow, a7);
                ab = _mm256_fmadd_ps(_mm256_set1_ps(speed[k]), wrow, ab);
                in_block += 1;
            }
            k += 1;
        }
        start = k;
        let mut spill = [[0.0f32; 8]; 8];
        let mut spill_b = [0.0f32; 8];
        for (s, a) in spill.iter_mut().zip([a0, a1, a2, a3, a4, a5, a6, a7]) {
            // SAFETY: `s` holds 8 floats.
            unsafe { _mm256_storeu_ps(s.as_mut_ptr(), a) };
        }
        // SAFETY: `spill_b` holds 8 floats.
        unsafe { _mm256_storeu_ps(spill_b.as_mut_ptr(), ab) };
        flush(&mut spill, &mut spill_b, m, b);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data(n: usize) -> (Vec<[f32; 8]>, Vec<f32>) {
        let mut rng = crate::synthetic::SplitMix64::new(17);
        let phi = (0..n)
            .map(|_| std::array::from_fn(|_| rng.uniform(-1.0, 1.0) as f32))
            .collect();
        let speed = (0..n).map(|_| rng.uniform(-2.0, 2.0) as f32).collect();
        (phi, speed)
    }

    #[test]
    fn residual_kernels_agree() {
        let model = [0.3, -0.2, 0.1, 0.5, -0.4, 0.2, 0.05, -0.07];
        for n in [0, 5, 8, 203, 1000] {
            let (phi, speed) = data(n);
            let (mut ra, mut rb) = (vec![0.0; n], vec![0.0; n]);
            let (mut ha, mut hb) = (vec![0; MEDIAN_BINS], vec![0; MEDIAN_BINS]);
            residuals_into(&phi, &speed, &model, &mut ra, &mut ha);
            residuals_generic(&phi, &speed, &model, &mut rb, &mut hb);
            for (a, b) in ra.iter().zip(&rb) {
                assert!((a - b).abs() < 1e-5, "{a} vs {b}");
            }
            // Bins differ only where a residual lies within rounding of a bin edge.
            let moved: u32 = ha.iter().zip(&hb).map(|(a, b)| a.abs_diff(*b)).sum();
            assert!(moved <= 2 + n as u32 / 200, "n {n}: {moved} moved");
            assert_eq!(ha.iter().sum::<u32>(), n as u32);
        }
    }

    #[test]
    fn normal_equation_kernels_agree() {
        for n in [0, 7, 300, 1500] {
            let (phi, speed) = data(n);
            let res: Vec<f32> = speed.iter().map(|s| s * 0.5).collect();
            let (mut ma, mut ba) = ([[0.0; 8]; 8], [0.0; 8]);
            let (mut mb, mut bb) = ([[0.0; 8]; 8], [0.0; 8]);
            normal_equations(&phi, &speed, &res, 0.8, &mut ma, &mut ba);
            normal_equations_generic(&phi, &speed, &res, 0.8, &mut mb, &mut bb);
            let tol = 1e-5 * (n as f64 + 1.0);
            for i in 0..8 {
                for j in 0..8 {
                    assert!((ma[i][j] - mb[i][j]).abs() < tol, "n {n} m{i}{j}");
                }
                assert!((ba[i] - bb[i]).abs() < tol, "n {n} b{i}");
            }
        }
    }
}
