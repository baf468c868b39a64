//! The bilinear kernels with AVX2, eight destination pixels per step: OpenCV-exact ([`opencv_step`], below)
//! and float bilinear ([`bilinear_step`]).
//!
//! Per pixel, the two tap rows are loaded as 8 bytes each into one 128-bit lane (`[r₀₀ g₀₀ b₀₀ r₀₁ g₀₁ b₀₁ · ·]`
//! and the row below), shuffled to byte pairs `(I₀₀, I₀₁), (I₁₀, I₁₁)` per channel, multiplied by the byte
//! weights `(32−aₓ, aₓ)` with `vpmaddubsw` (horizontal sums ≤ 32·255 fit 16 bits), then by `(32−a_y, a_y)` with
//! `vpmaddwd` into 32 bits, rounded with `(Σ + 2⁹) >> 10` and packed back to bytes. These are the integers
//! of the portable kernel (`opencv_pixel`), so both give OpenCV's result bit for bit.
//!
//! Unsafe code is confined to this module: the intrinsics need the `avx2` target feature (checked at run
//! time before an [`Avx2Source`] is made) and the tap loads are raw 8-byte reads, proven in bounds for each
//! 8-pixel step by checking its offsets against the source length (steps that fail the check — sentinel
//! offsets of border and rim pixels, taps in the source's last bytes — and row tails run the portable code).

#![allow(unsafe_code)]

use std::arch::x86_64::*;

use super::{bilinear_row_portable, opencv_row_portable};

/// A source image for the AVX2 kernels.
pub(super) struct Avx2Source<'a> {
    src: &'a [u8],
    stride: usize,
    /// The largest tap offset whose two 8-byte row reads stay inside `src`.
    max_offset: usize,
}

/// One 8-pixel vector step: source pointer, row stride, 8 offsets, 8 weight words, 24 output bytes.
type Step = unsafe fn(*const u8, usize, &[u32], &[u32], &mut [u8]);
/// The portable kernel of the same interpolation, for any number of pixels.
type Portable = fn(&[u8], usize, &[u32], &[u32], &mut [u8]);

impl<'a> Avx2Source<'a> {
    /// `None` when the CPU lacks AVX2 or the source is too small for 8-byte reads of two rows.
    pub(super) fn new(src: &'a [u8], stride: usize) -> Option<Self> {
        let max_offset = src.len().checked_sub(stride + 8)?;
        is_x86_feature_detected!("avx2").then_some(Self { src, stride, max_offset })
    }

    /// One OpenCV-exact destination row (`weights`: the packed weight bytes).
    pub(super) fn opencv_row(&self, offsets: &[u32], weights: &[u32], row: &mut [u8]) {
        self.row(offsets, weights, row, opencv_step, opencv_row_portable);
    }

    /// One float-bilinear destination row (`fractions`: `(a_y << 16) | aₓ`).
    pub(super) fn bilinear_row(&self, offsets: &[u32], fractions: &[u32], row: &mut [u8]) {
        self.row(offsets, fractions, row, bilinear_step, bilinear_row_portable);
    }

    #[inline(always)]
    fn row(&self, offsets: &[u32], words: &[u32], row: &mut [u8], step: Step, portable: Portable) {
        let n = offsets.len().min(words.len()).min(row.len() / 3);
        let steps = offsets[..n].chunks_exact(8).zip(words[..n].chunks_exact(8)).zip(row.chunks_exact_mut(24));
        for ((o, w), out) in steps {
            if o.iter().all(|&o| o as usize <= self.max_offset) {
                // SAFETY: AVX2 was detected in `new`; every offset is ≤ max_offset, so both 8-byte reads at
                // `o` and `o + stride` lie inside `src`; `o` and `w` hold 8 entries, `out` 24 bytes.
                unsafe { step(self.src.as_ptr(), self.stride, o, w, out) };
            } else {
                portable(self.src, self.stride, o, w, out);
            }
        }
        let tail = n / 8 * 8;
        portable(self.src, self.stride, &offsets[tail..n], &words[tail..n], &mut row[tail * 3..n * 3]);
    }
}

/// The taps of pixel `lo` (low lane) and `hi` (high lane): per lane 8 bytes of the top row, 8 of the bottom.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn load_pair(src: *const u8, stride: usize, lo: u32, hi: u32) -> __m256i {
    // SAFETY (caller): `lo`, `hi` ≤ max_offset, so the reads at `o` and `o + stride` are in bounds.
    let load = |o: u32| unsafe {
        let top = _mm_loadl_epi64(src.add(o as usize).cast());
        _mm_castpd_si128(_mm_loadh_pd(_mm_castsi128_pd(top), src.add(o as usize + stride).cast()))
    };
    _mm256_inserti128_si256::<1>(_mm256_castsi128_si256(load(lo)), load(hi))
}

/// Word `k` of `all` in every dword of the low lane, word `k + 4` in every dword of the high lane.
#[target_feature(enable = "avx2")]
#[inline]
fn spread(all: __m256i, k: i32) -> __m256i {
    _mm256_permutevar8x32_epi32(all, _mm256_setr_epi32(k, k, k, k, k + 4, k + 4, k + 4, k + 4))
}

/// Pixels `k` (low lane) and `k + 4` (high lane) of an 8-pixel step, as four 32-bit sums `[r g b 0]` per lane.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn pixel_pair(src: *const u8, stride: usize, lo: u32, hi: u32, weights: __m256i) -> __m256i {
    // SAFETY (caller): `lo`, `hi` ≤ max_offset.
    let taps = unsafe { load_pair(src, stride, lo, hi) };
    // Lane bytes 0..8 are the top row, 8..16 the bottom row: pair I₀₀,I₀₁ then I₁₀,I₁₁ per channel.
    let pairs = _mm256_shuffle_epi8(
        taps,
        _mm256_setr_epi8(
            0, 3, 8, 11, 1, 4, 9, 12, 2, 5, 10, 13, -1, -1, -1, -1, 0, 3, 8, 11, 1, 4, 9, 12, 2, 5, 10, 13, -1, -1, -1,
            -1,
        ),
    );
    // Each lane of `weights` holds its pixel's [32−aₓ, aₓ, 32−a_y, a_y] in every dword.
    let wx = _mm256_shuffle_epi8(
        weights,
        _mm256_setr_epi8(
            0, 1, 0, 1, 0, 1, 0, 1, 0, 1, 0, 1, -1, -1, -1, -1, 0, 1, 0, 1, 0, 1, 0, 1, 0, 1, 0, 1, -1, -1, -1, -1,
        ),
    );
    let wy = _mm256_shuffle_epi8(
        weights,
        _mm256_setr_epi8(
            2, -1, 3, -1, 2, -1, 3, -1, 2, -1, 3, -1, -1, -1, -1, -1, 2, -1, 3, -1, 2, -1, 3, -1, 2, -1, 3, -1, -1, -1,
            -1, -1,
        ),
    );
    let rows = _mm256_maddubs_epi16(pairs, wx);
    let sums = _mm256_madd_epi16(rows, wy);
    _mm256_srli_epi32::<10>(_mm256_add_epi32(sums, _mm256_set1_epi32(512)))
}

/// Eight OpenCV-exact pixels (offsets all readable).
#[target_feature(enable = "avx2")]
unsafe fn opencv_step(src: *const u8, stride: usize, offsets: &[u32], weights: &[u32], out: &mut [u8]) {
    // SAFETY: `weights` has 8 entries (32 bytes); the pair loads are covered by the caller's bounds check.
    let all = unsafe { _mm256_loadu_si256(weights.as_ptr().cast()) };
    let pixels =
        std::array::from_fn(|k| unsafe { pixel_pair(src, stride, offsets[k], offsets[k + 4], spread(all, k as i32)) });
    // SAFETY: `out` is exactly 24 bytes.
    unsafe { store_eight(pixels, out) };
}

/// Eight float-bilinear pixels ([`Interpolation::Bilinear`](super::Interpolation::Bilinear); offsets all
/// readable).
///
/// With s = 2¹⁶ and fractions (aₓ, a_y) in 1/s px the portable kernel computes
/// `Σ = (s−aₓ)(s−a_y)·I₀₀ + aₓ(s−a_y)·I₀₁ + (s−aₓ)a_y·I₁₀ + aₓa_y·I₁₁` and `(Σ + 2³¹) >> 32`. Here the rows
/// are first blended exactly in 32 bits, `Hᵣ = s·Iᵣ₀ + aₓ·(Iᵣ₁ − Iᵣ₀)` (|·| < 2²⁵), then
/// `Σ = s·H₀ + a_y·(H₁ − H₀)` (< 2⁴¹) and `(Σ + 2³¹) >> 32` exactly in 64 bits: the same integers.
#[target_feature(enable = "avx2")]
unsafe fn bilinear_step(src: *const u8, stride: usize, offsets: &[u32], fractions: &[u32], out: &mut [u8]) {
    // SAFETY: 8 fractions = 32 bytes.
    let all = unsafe { _mm256_loadu_si256(fractions.as_ptr().cast()) };
    let lane = |a: i8, b: i8, c: i8| {
        _mm256_setr_epi8(
            a, -1, -1, -1, b, -1, -1, -1, c, -1, -1, -1, -1, -1, -1, -1, a, -1, -1, -1, b, -1, -1, -1, c, -1, -1, -1,
            -1, -1, -1, -1,
        )
    };
    let (i00, i01, i10, i11) = (lane(0, 1, 2), lane(3, 4, 5), lane(8, 9, 10), lane(11, 12, 13));
    let mut sums = [_mm256_setzero_si256(); 4];
    for (k, sum) in sums.iter_mut().enumerate() {
        // SAFETY (caller): the offsets are ≤ max_offset.
        let taps = unsafe { load_pair(src, stride, offsets[k], offsets[k + 4]) };
        let f = spread(all, k as i32);
        let ax = _mm256_and_si256(f, _mm256_set1_epi32(0xffff));
        let ay = _mm256_srli_epi32::<16>(f);
        let blend = |left: __m256i, right: __m256i| {
            let (l, r) = (_mm256_shuffle_epi8(taps, left), _mm256_shuffle_epi8(taps, right));
            _mm256_add_epi32(_mm256_slli_epi32::<16>(l), _mm256_mullo_epi32(ax, _mm256_sub_epi32(r, l)))
        };
        let h0 = blend(i00, i01);
        let d = _mm256_sub_epi32(blend(i10, i11), h0);
        // Σ = s·H₀ + a_y·D in 64 bits, even and odd 32-bit lanes apart (vpmuldq multiplies the even ones);
        // the result, (Σ + 2³¹) >> 32, is the high half of each 64-bit sum.
        let low = _mm256_set1_epi64x(0xffff_ffff);
        let round = _mm256_set1_epi64x(1 << 31);
        let even = _mm256_add_epi64(
            _mm256_add_epi64(_mm256_slli_epi64::<16>(_mm256_and_si256(h0, low)), _mm256_mul_epi32(ay, d)),
            round,
        );
        let odd = _mm256_add_epi64(
            _mm256_add_epi64(
                _mm256_slli_epi64::<16>(_mm256_srli_epi64::<32>(h0)),
                _mm256_mul_epi32(_mm256_srli_epi64::<32>(ay), _mm256_srli_epi64::<32>(d)),
            ),
            round,
        );
        *sum = _mm256_blend_epi32::<0b1010_1010>(_mm256_srli_epi64::<32>(even), odd);
    }
    // SAFETY: `out` is exactly 24 bytes.
    unsafe { store_eight(sums, out) };
}

/// Packs eight `[r g b 0]` 32-bit pixels — pixel k in lane 0 and k + 4 in lane 1 of `sums[k]` — to 24 bytes.
#[target_feature(enable = "avx2")]
unsafe fn store_eight(sums: [__m256i; 4], out: &mut [u8]) {
    let compact = _mm256_setr_epi8(
        0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, -1, -1, -1, -1, 0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, -1, -1, -1, -1,
    );
    let bytes = _mm256_packus_epi16(_mm256_packus_epi32(sums[0], sums[1]), _mm256_packus_epi32(sums[2], sums[3]));
    let packed =
        _mm256_permutevar8x32_epi32(_mm256_shuffle_epi8(bytes, compact), _mm256_setr_epi32(0, 1, 2, 4, 5, 6, 3, 7));
    debug_assert!(out.len() >= 24);
    // SAFETY (caller): `out` holds 24 bytes: 16 + 8.
    unsafe {
        _mm_storeu_si128(out.as_mut_ptr().cast(), _mm256_castsi256_si128(packed));
        _mm_storel_epi64(out.as_mut_ptr().add(16).cast(), _mm256_extracti128_si256::<1>(packed));
    }
}
