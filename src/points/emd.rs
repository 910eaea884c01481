//! Earth mover's distance between equal-size point sets: the bijection φ minimising
//! Σ_a |a − φ(a)|² (paper B, Eq. 1 reports the mean). Exact by the Hungarian method (shortest
//! augmenting paths, O(n³), for small n and as the reference) and approximately by Bertsekas'
//! auction algorithm with ε-scaling (for large n; within n·ε of the optimum).

use rayon::prelude::*;

/// Candidate objects per person in the sparse auction.
const CANDIDATES: usize = 32;

fn d2<const D: usize>(a: &[f32; D], b: &[f32; D]) -> f64 {
    let mut s = 0.0;
    for k in 0..D {
        let t = (a[k] - b[k]) as f64;
        s += t * t;
    }
    s
}

/// The optimal assignment `phi[i]` (distinct indices into `b`) minimising Σ |a_i − b_phi(i)|²,
/// by the Hungarian method with potentials (Jonker–Volgenant style shortest augmenting paths).
/// Needs |a| ≤ |b| (with |a| < |b| the best-matched subset of `b` is used).
pub fn emd_assignment_exact<const D: usize>(a: &[[f32; D]], b: &[[f32; D]]) -> Vec<usize> {
    let n = a.len();
    let m = b.len();
    assert!(n <= m, "the first set must not be larger than the second");
    if n == 0 {
        return vec![];
    }
    // 1-based arrays as in the classic formulation: u (rows), v (cols), p[col] = row
    let inf = f64::INFINITY;
    let mut u = vec![0.0; n + 1];
    let mut v = vec![0.0; m + 1];
    let mut p = vec![0usize; m + 1];
    let mut way = vec![0usize; m + 1];
    let mut minv = vec![inf; m + 1];
    let mut used = vec![false; m + 1];
    for i in 1..=n {
        p[0] = i;
        let mut j0 = 0;
        minv.iter_mut().for_each(|x| *x = inf);
        used.iter_mut().for_each(|x| *x = false);
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let (mut delta, mut j1) = (inf, 0);
            for j in 1..=m {
                if !used[j] {
                    let cur = d2(&a[i0 - 1], &b[j - 1]) - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=m {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut phi = vec![0usize; n];
    for j in 1..=m {
        if p[j] != 0 {
            phi[p[j] - 1] = j - 1;
        }
    }
    phi
}

/// The `k` nearest of `points` for every query, flat (k per query).
fn nearest_lists<const D: usize>(points: &[[f32; D]], queries: &[[f32; D]], k: usize) -> Vec<u32> {
    let tree: kiddo::ImmutableKdTree<f32, D> =
        kiddo::ImmutableKdTree::new_from_slice(points).expect("non-empty");
    queries
        .par_iter()
        .flat_map_iter(|q| {
            tree.query(q)
                .nearest_n::<kiddo::SquaredEuclidean<f32>>(
                    std::num::NonZero::new(k).expect("k > 0"),
                )
                .execute()
                .into_iter()
                .map(|r| r.item)
        })
        .collect()
}

/// An approximately optimal assignment by the auction algorithm with ε-scaling: persons `a` bid
/// for objects `b` (benefit −|a − b|²), all unassigned persons in parallel each round (Jacobi
/// auction). The final ε is `eps_rel`·(squared diameter)/n, so the mean cost is within
/// `eps_rel`·(squared diameter)/n of the optimum. Needs |a| ≤ |b|.
pub fn emd_assignment_auction<const D: usize>(
    a: &[[f32; D]],
    b: &[[f32; D]],
    eps_rel: f64,
) -> Vec<usize> {
    emd_assignment_auction_bounded(a, b, eps_rel, u64::MAX).phi
}

/// Rounds with fewer bidders than this bid on one thread: the long tail of an auction is
/// thousands of rounds of a few bidders, where waking the pool costs more than the bids.
const PARALLEL_BIDDERS: usize = 256;

/// Candidates per person around its partner in the bisection's matching.
const PARTNER_CANDIDATES: usize = 16;

/// Bids of one person in one phase after which its candidate list grows.
const EXPAND_AFTER: u32 = 32;

/// Objects added to a person's candidates per expansion.
const EXPAND_BY: usize = 16;

/// The `count` objects of highest value −|a − b_j|² − p_j for person `q`, not in `have`, by a
/// scan over all objects; their values in f64.
fn best_objects<const D: usize>(
    q: &[f32; D],
    b: &[[f32; D]],
    price: &[f64],
    have: &[u32],
    count: usize,
) -> Vec<(f64, u32)> {
    let mut top: Vec<(f64, u32)> = Vec::with_capacity(count + 1);
    let mut floor = f64::NEG_INFINITY;
    for (j, bj) in b.iter().enumerate() {
        let mut e = 0.0f32;
        for k in 0..D {
            let t = q[k] - bj[k];
            e += t * t;
        }
        let val = -(e as f64) - price[j];
        if val <= floor && top.len() == count {
            continue;
        }
        if have.contains(&(j as u32)) {
            continue;
        }
        let at = top.partition_point(|t| t.0 >= val);
        top.insert(at, (val, j as u32));
        if top.len() > count {
            top.pop();
        }
        if top.len() == count {
            floor = top[count - 1].0;
        }
    }
    // the values in f64, as the bids compute them
    for t in &mut top {
        t.0 = -d2(q, &b[t.1 as usize]) - price[t.1 as usize];
    }
    top
}

/// What a budgeted auction found ([`emd_assignment_auction_bounded`]).
#[derive(Debug, Clone)]
pub struct Auction {
    /// The assignment (distinct indices into `b`).
    pub phi: Vec<usize>,
    /// The ε of the last phase it finished: relative to (squared diameter)/n, the `eps_rel` it
    /// reached (the requested one unless the budget ran out first).
    pub eps_rel: f64,
    /// A certified lower bound of the optimal total cost (the dual objective of the final
    /// prices): the optimum lies in [lower_bound, cost of `phi`].
    pub lower_bound: f64,
}

/// [`emd_assignment_auction`] within a budget of `budget` person–object value evaluations:
/// ε-scaling phases run until the requested ε or until the next phase would exceed the budget;
/// the result is the last finished phase's assignment with a certified lower bound of the
/// optimum (one scan of all n × m values), so a caller knows how far from optimal it can be.
/// Clouds that differ a lot (a line against a drop, uniform against Gaussian) make price wars
/// in the late phases that cost hundreds of times the usual work; their early phases are cheap
/// and already within a fraction of a percent.
///
/// Each person bids among a candidate list, first its 32 nearest objects; a person that bids
/// more than [`EXPAND_AFTER`] times in a phase (a price war over a few objects) gets the
/// [`EXPAND_BY`] objects of best value over all objects added to its list.
pub fn emd_assignment_auction_bounded<const D: usize>(
    a: &[[f32; D]],
    b: &[[f32; D]],
    eps_rel: f64,
    budget: u64,
) -> Auction {
    let n = a.len();
    let m = b.len();
    assert!(n <= m, "the first set must not be larger than the second");
    if n == 0 {
        return Auction {
            phi: vec![],
            eps_rel,
            lower_bound: 0.0,
        };
    }
    let mut work = 0u64;
    // cost scale: the squared diameter of the union's bounding box
    let mut lo = [f32::INFINITY; D];
    let mut hi = [f32::NEG_INFINITY; D];
    for x in a.iter().chain(b) {
        for k in 0..D {
            lo[k] = lo[k].min(x[k]);
            hi[k] = hi[k].max(x[k]);
        }
    }
    let scale = d2(&lo, &hi).max(1e-30);
    let eps_final = eps_rel * scale / n as f64;
    let mut price = vec![0.0f64; m];
    let mut owner: Vec<usize> = vec![usize::MAX; m]; // object -> person
    let mut assigned: Vec<usize> = vec![usize::MAX; n]; // person -> object
    let mut eps = scale / 4.0;
    let k = m.min(CANDIDATES);
    let all = k == m;
    let mut cand: Vec<Vec<u32>> = if all {
        vec![(0..m as u32).collect(); 1]
    } else {
        // a person's nearest objects, and the objects nearest to its partner in the
        // bisection's matching: where the transport goes far (a cloud against a much denser
        // one), its optimal partner is near the bisection's, not near itself
        let near = nearest_lists(b, a, k);
        let guide = emd_assignment_bisect(a, b);
        let partners: Vec<[f32; D]> = guide.iter().map(|&j| b[j]).collect();
        let kp = m.min(PARTNER_CANDIDATES);
        let around = nearest_lists(b, &partners, kp);
        work += (n * (k + kp)) as u64;
        (0..n)
            .map(|i| {
                let mut c = near[i * k..(i + 1) * k].to_vec();
                c.extend(&around[i * kp..(i + 1) * kp]);
                c.sort_unstable();
                c.dedup();
                c
            })
            .collect()
    };
    let list = |i: usize| if all { 0 } else { i };
    work += (n * k) as u64;
    let mut nbids = vec![0u32; n];
    // the last finished phase: its assignment, prices and ε
    let mut done: Option<(Vec<usize>, Vec<f64>, f64)> = None;
    'phases: loop {
        // each phase starts from the current prices with an empty assignment
        nbids.iter_mut().for_each(|c| *c = 0);
        owner.iter_mut().for_each(|o| *o = usize::MAX);
        assigned.iter_mut().for_each(|o| *o = usize::MAX);
        let mut unassigned: Vec<usize> = (0..n).collect();
        loop {
            while !unassigned.is_empty() {
                work += unassigned
                    .iter()
                    .map(|&i| cand[list(i)].len() as u64)
                    .sum::<u64>();
                if work > budget && done.is_some() {
                    break 'phases;
                }
                // bids: (object, person, bid price)
                let bid = |&i: &usize| {
                    let (mut best, mut second, mut bj) = (f64::NEG_INFINITY, f64::NEG_INFINITY, 0);
                    for &j in &cand[list(i)] {
                        let j = j as usize;
                        let val = -d2(&a[i], &b[j]) - price[j];
                        if val > best {
                            second = best;
                            best = val;
                            bj = j;
                        } else if val > second {
                            second = val;
                        }
                    }
                    let second = if second.is_finite() { second } else { best };
                    (bj, i, price[bj] + (best - second) + eps)
                };
                let mut bids: Vec<(usize, usize, f64)> = if unassigned.len() < PARALLEL_BIDDERS {
                    unassigned.iter().map(bid).collect()
                } else {
                    unassigned.par_iter().map(bid).collect()
                };
                // a person in a price war over its few candidates gets more
                if !all {
                    let grow: Vec<usize> = bids
                        .iter()
                        .map(|&(_, i, _)| i)
                        .filter(|&i| {
                            nbids[i] += 1;
                            nbids[i] > EXPAND_AFTER
                        })
                        .collect();
                    if !grow.is_empty() {
                        work += (grow.len() * m) as u64;
                        let more: Vec<Vec<(f64, u32)>> = grow
                            .par_iter()
                            .map(|&i| best_objects(&a[i], b, &price, &cand[i], EXPAND_BY))
                            .collect();
                        for (&i, add) in grow.iter().zip(more) {
                            cand[i].extend(add.into_iter().map(|t| t.1));
                            nbids[i] = 0;
                        }
                    }
                }
                // sorted by object, then highest bid, then lowest person: the first of each run
                // wins (touches only the objects bid on, so the long tail of small rounds stays
                // cheap)
                bids.sort_unstable_by(|x, y| {
                    x.0.cmp(&y.0).then(y.2.total_cmp(&x.2)).then(x.1.cmp(&y.1))
                });
                let mut next = Vec::new();
                for (k, &(j, i, bid)) in bids.iter().enumerate() {
                    if k > 0 && bids[k - 1].0 == j {
                        next.push(i); // outbid in this round
                        continue;
                    }
                    if owner[j] != usize::MAX {
                        let prev = owner[j];
                        assigned[prev] = usize::MAX;
                        next.push(prev);
                    }
                    owner[j] = i;
                    assigned[i] = j;
                    price[j] = bid;
                }
                next.sort_unstable();
                next.dedup();
                unassigned = next;
            }
            if all || eps > eps_final {
                break;
            }
            // ε-complementary slackness over all objects, not only the candidates: persons that
            // would gain more than ε elsewhere get those objects and bid again
            work += (n * m) as u64;
            if work > budget && done.is_some() {
                break 'phases;
            }
            let violations: Vec<(usize, Vec<(f64, u32)>)> = (0..n)
                .into_par_iter()
                .filter_map(|i| {
                    let j = assigned[i];
                    let mine = -d2(&a[i], &b[j]) - price[j];
                    let top = best_objects(&a[i], b, &price, &cand[i], EXPAND_BY);
                    (top.first().is_some_and(|t| t.0 > mine + eps)).then_some((i, top))
                })
                .collect();
            if violations.is_empty() {
                break;
            }
            for (i, top) in violations {
                cand[i].extend(top.into_iter().map(|t| t.1));
                owner[assigned[i]] = usize::MAX;
                assigned[i] = usize::MAX;
                unassigned.push(i);
            }
        }
        let last = eps <= eps_final;
        done = Some((std::mem::take(&mut assigned), price.clone(), eps));
        if last {
            break;
        }
        assigned = vec![usize::MAX; n];
        eps = (eps / 5.0).max(eps_final);
    }
    let (phi, price, eps) = done.expect("the first phase always finishes");
    // weak duality holds for any prices ≥ 0: with |a| < |b| the objects left over keep the
    // prices of their old bids, above the assigned ones', which loosens the bound; all prices
    // lowered by the least assigned price (clamped at 0) make it tight again
    let lower_bound = if n < m {
        let least = phi.iter().map(|&j| price[j]).fold(f64::INFINITY, f64::min);
        let shifted: Vec<f64> = price.iter().map(|&p| (p - least).max(0.0)).collect();
        dual_bound(a, b, &price).max(dual_bound(a, b, &shifted))
    } else {
        dual_bound(a, b, &price)
    };
    Auction {
        lower_bound,
        phi,
        eps_rel: eps * n as f64 / scale,
    }
}

/// The dual objective Σ_i min_j (|a_i − b_j|² + p_j) − Σ_j p_j of object prices p ≥ 0: a lower
/// bound of the optimal assignment's total cost (weak duality of the assignment LP, also when
/// |a| < |b|).
fn dual_bound<const D: usize>(a: &[[f32; D]], b: &[[f32; D]], price: &[f64]) -> f64 {
    let per: Vec<f64> = a
        .par_iter()
        .map(|q| {
            b.iter()
                .zip(price)
                .map(|(bj, &p)| d2(q, bj) + p)
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    per.iter().sum::<f64>() - price.iter().sum::<f64>()
}

/// Leaf size of [`emd_assignment_bisect`].
pub const BISECT_LEAF: usize = 128;

/// A fast approximate assignment (|a| ≤ |b|) by recursive bisection: both sets are split at the
/// same rank along the widest axis of their common bounding box (in proportion to their sizes;
/// the optimal matching in 1D is the monotone one), down to leaves of at most [`BISECT_LEAF`]
/// targets that are matched exactly, then polished by pairwise swaps between each point and its
/// nearest neighbours while they lower the cost. O(n log n); unlike the auction it does not slow
/// down on degenerate inputs (an untrained upsampler's r copies of every point on top of each
/// other, far from their targets).
pub fn emd_assignment_bisect<const D: usize>(a: &[[f32; D]], b: &[[f32; D]]) -> Vec<usize> {
    let n = a.len();
    assert!(
        n <= b.len(),
        "the first set must not be larger than the second"
    );
    let mut phi = vec![usize::MAX; n];
    if n == 0 {
        return phi;
    }
    let mut ai: Vec<u32> = (0..n as u32).collect();
    let mut bi: Vec<u32> = (0..b.len() as u32).collect();
    let pairs = bisect(a, b, &mut ai, &mut bi);
    for (i, j) in pairs {
        phi[i as usize] = j as usize;
    }
    polish(a, b, &mut phi);
    phi
}

fn bisect<const D: usize>(
    a: &[[f32; D]],
    b: &[[f32; D]],
    ai: &mut [u32],
    bi: &mut [u32],
) -> Vec<(u32, u32)> {
    if ai.is_empty() {
        return vec![];
    }
    if bi.len() <= BISECT_LEAF || ai.len() == 1 {
        let sa: Vec<[f32; D]> = ai.iter().map(|&i| a[i as usize]).collect();
        let sb: Vec<[f32; D]> = bi.iter().map(|&j| b[j as usize]).collect();
        let phi = emd_assignment_exact(&sa, &sb);
        return ai.iter().zip(phi).map(|(&i, j)| (i, bi[j])).collect();
    }
    let mut lo = [f32::INFINITY; D];
    let mut hi = [f32::NEG_INFINITY; D];
    for p in ai
        .iter()
        .map(|&i| &a[i as usize])
        .chain(bi.iter().map(|&j| &b[j as usize]))
    {
        for k in 0..D {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let axis = (0..D)
        .max_by(|&x, &y| (hi[x] - lo[x]).total_cmp(&(hi[y] - lo[y])))
        .unwrap_or(0);
    let na = ai.len() / 2;
    // targets in proportion, leaving each half at least as many targets as points
    let nb = ((bi.len() as f64 * na as f64 / ai.len() as f64).round() as usize)
        .max(na)
        .min(bi.len() - (ai.len() - na));
    let key = |p: &[f32; D]| p[axis];
    if na > 0 {
        ai.select_nth_unstable_by(na, |&x, &y| {
            key(&a[x as usize]).total_cmp(&key(&a[y as usize]))
        });
    }
    if nb > 0 && nb < bi.len() {
        bi.select_nth_unstable_by(nb, |&x, &y| {
            key(&b[x as usize]).total_cmp(&key(&b[y as usize]))
        });
    }
    let (a0, a1) = ai.split_at_mut(na);
    let (b0, b1) = bi.split_at_mut(nb);
    let (mut l, r) = rayon::join(|| bisect(a, b, a0, b0), || bisect(a, b, a1, b1));
    l.extend(r);
    l
}

/// Pairwise swaps φ(i) ↔ φ(j) among each point's nearest points while they lower the cost.
fn polish<const D: usize>(a: &[[f32; D]], b: &[[f32; D]], phi: &mut [usize]) {
    let n = a.len();
    if n < 2 {
        return;
    }
    let k = n.min(9);
    let nbrs = nearest_lists(a, a, k);
    for _ in 0..4 {
        let mut swaps = 0;
        for i in 0..n {
            for &j in &nbrs[i * k..(i + 1) * k] {
                let j = j as usize;
                if j == i {
                    continue;
                }
                let now = d2(&a[i], &b[phi[i]]) + d2(&a[j], &b[phi[j]]);
                let swapped = d2(&a[i], &b[phi[j]]) + d2(&a[j], &b[phi[i]]);
                if swapped < now - 1e-12 {
                    phi.swap(i, j);
                    swaps += 1;
                }
            }
        }
        if swaps == 0 {
            break;
        }
    }
}

/// Mean squared matched distance (1/n) Σ |a_i − b_phi(i)|² of an assignment.
pub fn assignment_cost<const D: usize>(a: &[[f32; D]], b: &[[f32; D]], phi: &[usize]) -> f64 {
    if a.is_empty() {
        return 0.0;
    }
    a.iter().zip(phi).map(|(x, &j)| d2(x, &b[j])).sum::<f64>() / a.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::testutil::Lcg;

    fn cloud(n: usize, seed: u64) -> Vec<[f32; 3]> {
        let mut r = Lcg(seed);
        (0..n)
            .map(|_| [r.next_f32(), r.next_f32(), r.next_f32()])
            .collect()
    }

    fn brute_force(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
        fn rec(
            a: &[[f32; 3]],
            b: &[[f32; 3]],
            k: usize,
            used: &mut Vec<bool>,
            acc: f64,
            best: &mut f64,
        ) {
            if k == a.len() {
                *best = best.min(acc);
                return;
            }
            for j in 0..b.len() {
                if !used[j] {
                    used[j] = true;
                    rec(a, b, k + 1, used, acc + d2(&a[k], &b[j]), best);
                    used[j] = false;
                }
            }
        }
        let mut best = f64::INFINITY;
        rec(a, b, 0, &mut vec![false; b.len()], 0.0, &mut best);
        best / a.len() as f64
    }

    #[test]
    fn exact_equals_brute_force_for_small_n() {
        for n in 1..=7 {
            let (a, b) = (cloud(n, 10 + n as u64), cloud(n, 100 + n as u64));
            let phi = emd_assignment_exact(&a, &b);
            let mut s = phi.clone();
            s.sort();
            assert_eq!(s, (0..n).collect::<Vec<_>>(), "not a bijection");
            let (c, bf) = (assignment_cost(&a, &b, &phi), brute_force(&a, &b));
            assert!((c - bf).abs() < 1e-9, "n={n}: {c} vs brute force {bf}");
            let au = assignment_cost(&a, &b, &emd_assignment_auction(&a, &b, 1e-4));
            assert!(au <= bf * (1.0 + 1e-3) + 1e-12, "auction {au} vs {bf}");
        }
    }

    #[test]
    fn auction_within_one_percent_at_n_1000_and_invariances() {
        let (a, b) = (cloud(1000, 1), cloud(1000, 2));
        let exact = assignment_cost(&a, &b, &emd_assignment_exact(&a, &b));
        let phi = emd_assignment_auction(&a, &b, 1e-3);
        let mut s = phi.clone();
        s.sort();
        assert_eq!(s, (0..1000).collect::<Vec<_>>());
        let au = assignment_cost(&a, &b, &phi);
        assert!(
            au >= exact - 1e-12 && au <= exact * 1.01,
            "auction {au} vs exact {exact}"
        );
        // identical clouds: 0; symmetric; invariant to permuting either cloud
        assert_eq!(assignment_cost(&a, &a, &emd_assignment_exact(&a, &a)), 0.0);
        let ba = assignment_cost(&b, &a, &emd_assignment_exact(&b, &a));
        assert!((ba - exact).abs() < 1e-9);
        let mut perm: Vec<[f32; 3]> = b.clone();
        perm.reverse();
        perm.swap(3, 500);
        let pc = assignment_cost(&a, &perm, &emd_assignment_exact(&a, &perm));
        assert!((pc - exact).abs() < 1e-9);
    }

    /// Clouds that differ a lot (issue 38.6: a line against a drop took 76 s): the bounded
    /// auction brackets the exact optimum between its certified lower bound and its cost, within
    /// 1%, and stays within its work budget.
    #[test]
    fn the_bounded_auction_brackets_the_optimum_on_clouds_that_differ_a_lot() {
        let n = 900;
        let uniform = cloud(n, 7);
        let line: Vec<[f32; 3]> = (0..n).map(|i| [i as f32 / n as f32, 0.5, 0.5]).collect();
        let mut s = 11u64;
        let mut r = move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32 + 0.5) / (1u64 << 24) as f32
        };
        let drop: Vec<[f32; 3]> = (0..n)
            .map(|_| std::array::from_fn(|_| 0.5 + 0.05 * (r() + r() + r() - 1.5)))
            .collect();
        for (name, a, b) in [
            ("line", &uniform, &line),
            ("drop", &uniform, &drop),
            ("same", &uniform, &cloud(n, 8)),
        ] {
            let exact = assignment_cost(a, b, &emd_assignment_exact(a, b)) * n as f64;
            let au = emd_assignment_auction_bounded(a, b, 1e-3, 12_000 * n as u64);
            let mut seen = au.phi.clone();
            seen.sort();
            seen.dedup();
            assert_eq!(seen.len(), n, "{name}: a bijection");
            let cost = assignment_cost(a, b, &au.phi) * n as f64;
            assert!(
                au.lower_bound <= exact * (1.0 + 1e-9) && exact <= cost * (1.0 + 1e-9),
                "{name}: {} <= {exact} <= {cost}",
                au.lower_bound
            );
            assert!(cost <= exact * 1.01, "{name}: {cost} vs exact {exact}");
            assert!(
                au.lower_bound >= exact * 0.99,
                "{name}: bound {} vs {exact}",
                au.lower_bound
            );
        }
        // a budget too small for the late phases keeps an earlier phase, still bracketing
        let tight = emd_assignment_auction_bounded(&uniform, &line, 1e-3, 200 * n as u64);
        let exact =
            assignment_cost(&uniform, &line, &emd_assignment_exact(&uniform, &line)) * n as f64;
        let cost = assignment_cost(&uniform, &line, &tight.phi) * n as f64;
        assert!(
            tight.eps_rel > 1e-3,
            "stopped early: eps_rel {}",
            tight.eps_rel
        );
        assert!(tight.lower_bound <= exact && exact <= cost * (1.0 + 1e-9));
    }

    #[test]
    fn bisection_is_a_near_optimal_injection() {
        let a = cloud(600, 31);
        let b = cloud(700, 32);
        let phi = emd_assignment_bisect(&a, &b);
        let mut seen = phi.clone();
        seen.sort();
        seen.dedup();
        assert_eq!(seen.len(), 600, "distinct targets");
        let exact = assignment_cost(&a, &b, &emd_assignment_exact(&a, &b));
        let approx = assignment_cost(&a, &b, &phi);
        eprintln!("exact {exact}, bisection {approx}");
        assert!(
            approx >= exact - 1e-9 && approx < 1.25 * exact,
            "exact {exact}, bisection {approx}"
        );
    }
}
