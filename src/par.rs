//! Parallel reductions whose result does not depend on the thread count or on work stealing.
//!
//! Rayon's `sum`, `fold` and `reduce` combine partial results in a tree whose shape depends on
//! which worker stole which half, so a floating-point sum differs in its last bits from run to
//! run. Every reduction here splits its input into a fixed number of contiguous parts
//! ([`PARTS`], or fewer for short inputs), folds each part sequentially and combines the parts
//! in their order: the same bytes for every run and every `--threads`.

use rayon::prelude::*;

/// How many parts a reduction splits its input into (independent of the thread pool, enough to
/// keep 16 workers busy when parts are uneven).
pub const PARTS: usize = 64;

/// The part length that splits `len` items into at most [`PARTS`] parts.
pub fn part_len(len: usize) -> usize {
    len.div_ceil(PARTS).max(1)
}

/// Folds each of the fixed parts of `iter` sequentially from `identity()` and combines the
/// parts' results left to right with `combine`.
pub fn fold_ordered<I, A, ID, F, C>(iter: I, identity: ID, fold: F, combine: C) -> A
where
    I: IndexedParallelIterator,
    A: Send,
    ID: Fn() -> A + Sync + Send,
    F: Fn(A, I::Item) -> A + Sync + Send,
    C: FnMut(A, A) -> A,
{
    let chunk = part_len(iter.len());
    let parts: Vec<A> = iter.fold_chunks(chunk, &identity, fold).collect();
    parts.into_iter().reduce(combine).unwrap_or_else(identity)
}

/// Σ f(item) in f64, in the fixed order of [`fold_ordered`].
pub fn sum_f64<I, F>(iter: I, f: F) -> f64
where
    I: IndexedParallelIterator,
    F: Fn(I::Item) -> f64 + Sync + Send,
{
    fold_ordered(iter, || 0.0, |s, x| s + f(x), |a, b| a + b)
}

/// The element-wise sum of equally long vectors, each element summed over `parts` in order
/// (the elements in parallel).
pub fn add_vectors<T>(parts: &[Vec<T>]) -> Vec<T>
where
    T: Copy + Default + std::ops::AddAssign + Send + Sync,
{
    let n = parts.first().map_or(0, Vec::len);
    let mut out = vec![T::default(); n];
    out.par_chunks_mut(4096).enumerate().for_each(|(c, o)| {
        let range = c * 4096..c * 4096 + o.len();
        for p in parts {
            for (y, &x) in o.iter_mut().zip(&p[range.clone()]) {
                *y += x;
            }
        }
    });
    out
}

/// Folds the fixed parts of `iter` into vectors (from `identity()`) and sums them element-wise
/// in order: for gradients accumulated over a grid.
pub fn fold_vectors<I, T, ID, F>(iter: I, identity: ID, fold: F) -> Vec<T>
where
    I: IndexedParallelIterator,
    T: Copy + Default + std::ops::AddAssign + Send + Sync,
    ID: Fn() -> Vec<T> + Sync + Send,
    F: Fn(Vec<T>, I::Item) -> Vec<T> + Sync + Send,
{
    let chunk = part_len(iter.len());
    let parts: Vec<Vec<T>> = iter.fold_chunks(chunk, &identity, fold).collect();
    if parts.is_empty() {
        return identity();
    }
    add_vectors(&parts)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Values whose sum depends on the order of addition in f32 and f64.
    fn awkward(n: usize) -> Vec<f64> {
        (0..n)
            .map(|i| {
                let x = ((i * 7919) % 1000) as f64;
                if i % 3 == 0 {
                    x * 1e12
                } else {
                    x * 1e-7 - 0.3
                }
            })
            .collect()
    }

    fn in_pool<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(f)
    }

    #[test]
    fn sums_are_the_same_bits_for_every_thread_count() {
        let v = awkward(100_003);
        let one = in_pool(1, || sum_f64(v.par_iter(), |&x| x));
        for threads in [2, 3, 8] {
            for _ in 0..5 {
                let s = in_pool(threads, || sum_f64(v.par_iter(), |&x| x));
                assert_eq!(s.to_bits(), one.to_bits(), "{threads} threads");
            }
        }
        // and equal to the sequential sum of the parts in order
        let want: f64 = v
            .chunks(part_len(v.len()))
            .map(|c| c.iter().sum::<f64>())
            .sum();
        assert_eq!(one.to_bits(), want.to_bits());
    }

    #[test]
    fn vector_folds_add_every_item_once_in_order() {
        let v = awkward(5_001);
        let fold = |threads| {
            in_pool(threads, || {
                fold_vectors(
                    v.par_iter().enumerate(),
                    || vec![0f64; 3],
                    |mut acc, (i, &x)| {
                        acc[i % 3] += x;
                        acc
                    },
                )
            })
        };
        let one = fold(1);
        assert_eq!(fold(4), one);
        for k in 0..3 {
            let want: f64 = v
                .chunks(part_len(v.len()))
                .map(|c| {
                    let base = c.as_ptr() as usize - v.as_ptr() as usize;
                    let base = base / std::mem::size_of::<f64>();
                    c.iter()
                        .enumerate()
                        .filter(|(j, _)| (base + j) % 3 == k)
                        .map(|(_, x)| x)
                        .sum::<f64>()
                })
                .sum();
            assert_eq!(one[k].to_bits(), want.to_bits(), "component {k}");
        }
        let empty = fold_vectors(
            Vec::<f64>::new().into_par_iter(),
            || vec![0f64; 2],
            |a, _| a,
        );
        assert_eq!(empty, vec![0.0; 2]);
    }
}
