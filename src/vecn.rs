//! Small fixed-size vector helpers for points as `[f32; D]` (the one place the arithmetic lives,
//! so that the 2D and 3D code paths are the same source).

#[inline(always)]
pub fn add<const D: usize>(a: [f32; D], b: [f32; D]) -> [f32; D] {
    std::array::from_fn(|i| a[i] + b[i])
}

#[inline(always)]
pub fn sub<const D: usize>(a: [f32; D], b: [f32; D]) -> [f32; D] {
    std::array::from_fn(|i| a[i] - b[i])
}

#[inline(always)]
pub fn scale<const D: usize>(a: [f32; D], s: f32) -> [f32; D] {
    std::array::from_fn(|i| a[i] * s)
}

/// `a + s·b`
#[inline(always)]
pub fn axpy<const D: usize>(a: [f32; D], s: f32, b: [f32; D]) -> [f32; D] {
    std::array::from_fn(|i| a[i] + s * b[i])
}

#[inline(always)]
pub fn dot<const D: usize>(a: [f32; D], b: [f32; D]) -> f32 {
    let mut s = 0.0;
    for i in 0..D {
        s += a[i] * b[i];
    }
    s
}

#[inline(always)]
pub fn norm2<const D: usize>(a: [f32; D]) -> f32 {
    dot(a, a)
}

#[inline(always)]
pub fn norm<const D: usize>(a: [f32; D]) -> f32 {
    dot(a, a).sqrt()
}

#[inline(always)]
pub fn zero<const D: usize>() -> [f32; D] {
    [0.0; D]
}
