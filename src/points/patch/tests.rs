use super::*;

/// Jittered lattice points of spacing s inside a ball (3D) or disc (2D) of radius r at c.
fn blob<const D: usize>(c: [f32; D], r: f32, s: f32, seed: u64) -> Vec<[f32; D]> {
    crate::testutil::lattice_ball(c, r, s, 0.0, seed)
}

fn tracked<const D: usize>(pos: Vec<[f32; D]>, vel: [f32; D]) -> Tracked<D> {
    let v = vec![vel; pos.len()];
    Tracked::new(pos, v, None).unwrap()
}

#[test]
fn downsampling_ratio_is_the_factor() {
    let s = 0.01;
    let pos2 = blob::<2>([0.5; 2], 0.3, s, 1);
    let sub2 = downsample_subset(&pos2, s, 9.0, 3);
    let r2 = pos2.len() as f32 / sub2.len() as f32;
    assert!((r2 / 9.0 - 1.0).abs() < 0.15, "2D ratio {r2}");
    let pos3 = blob::<3>([0.5; 3], 0.12, s, 2);
    let sub3 = downsample_subset(&pos3, s, 8.0, 3);
    let r3 = pos3.len() as f32 / sub3.len() as f32;
    assert!((r3 / 8.0 - 1.0).abs() < 0.15, "3D ratio {r3}");
    // a subset, sorted, reproducible
    assert!(sub3.windows(2).all(|w| w[0] < w[1]));
    assert_eq!(sub3, downsample_subset(&pos3, s, 8.0, 3));
}

#[test]
fn smoothing_moves_towards_the_neighbourhood_mean_and_averages_velocity() {
    let pos: Vec<[f32; 2]> = vec![[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]];
    let vel = vec![[1.0, 0.0], [3.0, 0.0], [2.0, 0.0]];
    let t = Tracked::new(pos.clone(), vel, None).unwrap();
    let grid = CellGrid::build(1.0, &pos);
    let (p, v) = smoothed_subset(&t, &grid, &[0], 0.5, 0.5);
    // nobody else within 0.5: unchanged
    assert_eq!((p[0], v[0]), ([0.0, 0.0], [1.0, 0.0]));
    let (p, v) = smoothed_subset(&t, &grid, &[0], 2.0, 1.0);
    // weights (1 − d²/4)²: self 1, the two others 0.5625 each
    let w = 0.5625f32;
    let m = w / (1.0 + 2.0 * w);
    assert!(
        (p[0][0] - m).abs() < 1e-6 && (p[0][1] - m).abs() < 1e-6,
        "{p:?}"
    );
    assert!((v[0][0] - (1.0 + 5.0 * w) / (1.0 + 2.0 * w)).abs() < 1e-6);
}

/// Three frames of a cloud translating with velocity v (frame interval dt).
fn moving<const D: usize>(pos: &[[f32; D]], v: [f32; D], dt: f32) -> [Tracked<D>; 3] {
    std::array::from_fn(|f| {
        let shift = vecn::scale(v, (f as f32 - 1.0) * dt);
        tracked(pos.iter().map(|&p| vecn::add(p, shift)).collect(), v)
    })
}

#[test]
fn pairs_are_normalised_padded_and_follow_the_centre() {
    let s = 0.01f32;
    let hi_pos = blob::<3>([0.5; 3], 0.1, s, 5);
    let v = [0.3, -0.2, 0.1];
    let dt = 0.02;
    let hi = moving(&hi_pos, v, dt);
    let sub = downsample_subset(&hi[1].pos, s, 8.0, 1);
    let lo: [Tracked<3>; 3] = std::array::from_fn(|f| {
        let pos = sub.iter().map(|&i| hi[f].pos[i]).collect();
        hi[f].select(&sub, pos, vec![v; sub.len()])
    });
    let lo_grid = CellGrid::build(0.015, &lo[1].pos);
    let hi_grid = CellGrid::build(0.015, &hi[1].pos);
    let centers = pair_centers(&lo[1], 2.0 * s, 2.0 * s, 0.06, 5, 9);
    assert!(!centers.is_empty());
    let p = PairParams {
        radius: 0.06,
        k_max: 200,
        n_max: 1500,
        dt,
        seed: 0,
    };
    for &c in &centers {
        let pair = extract_pair(
            [&lo[0], &lo[1], &lo[2]],
            &lo_grid,
            [&hi[0], &hi[1], &hi[2]],
            &hi_grid,
            c,
            &p,
        )
        .unwrap();
        assert!(pair.k > 0 && pair.n > pair.k && !pair.input_truncated);
        for f in 0..3 {
            // the centre is the same particle in each frame
            let i = lo[f].find(c).unwrap();
            assert_eq!(pair.center[f], lo[f].pos[i]);
            for row in 0..p.k_max {
                let r = &pair.x[(f * p.k_max + row) * 6..(f * p.k_max + row + 1) * 6];
                if row < pair.k {
                    assert!(r[..3].iter().all(|v| (-1.0..=1.0).contains(v)), "{r:?}");
                    // rigid translation: no velocity relative to the centre
                    assert!(r[3..].iter().all(|v| v.abs() < 1e-6));
                } else {
                    assert!(r.iter().all(|&v| v == PAD));
                }
            }
            for row in 0..p.n_max {
                let r = &pair.y[(f * p.n_max + row) * 3..(f * p.n_max + row + 1) * 3];
                if row < pair.n {
                    assert!(r.iter().all(|v| (-1.0..=1.0).contains(v)));
                    // the same particle in every frame: identical patch coordinates
                    let r1 = &pair.y[(p.n_max + row) * 3..(p.n_max + row + 1) * 3];
                    for k in 0..3 {
                        assert!((r[k] - r1[k]).abs() < 1e-5);
                    }
                } else {
                    assert!(r.iter().all(|&v| v == PAD));
                }
            }
        }
        // the target holds every high-res point within R of the centre
        let ci = pair.center[1];
        let want = hi[1]
            .pos
            .iter()
            .filter(|&&q| vecn::norm(vecn::sub(q, ci)) <= 0.06)
            .count();
        assert_eq!(pair.n, want);
    }
    // k_max smaller than a patch: a seeded subset of k_max, the same particles in all frames
    let small = PairParams { k_max: 10, ..p };
    let pair = extract_pair(
        [&lo[0], &lo[1], &lo[2]],
        &lo_grid,
        [&hi[0], &hi[1], &hi[2]],
        &hi_grid,
        centers[0],
        &small,
    )
    .unwrap();
    assert!(pair.input_truncated && pair.k == 10);
    for row in 0..10 {
        for k in 0..3 {
            let a = pair.x[row * 6 + k];
            let b = pair.x[(2 * 10 + row) * 6 + k];
            assert!((a - b).abs() < 1e-5, "row {row} moved in patch coordinates");
        }
    }
}

/// Frame f of a blob translating and rotating about its own (moving) centre.
fn rigid_frame(base: &[[f32; 3]], f: usize) -> Tracked<3> {
    let t = f as f32;
    let angle = 0.05 * t;
    let (s, c) = angle.sin_cos();
    let shift = [0.01 * t, 0.004 * t, -0.006 * t];
    let pos: Vec<[f32; 3]> = base
        .iter()
        .map(|p| {
            let d = vecn::sub(*p, [0.5; 3]);
            let r = [c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]];
            vecn::add(vecn::add(r, [0.5; 3]), shift)
        })
        .collect();
    tracked(pos, [0.0; 3])
}

#[test]
fn decomposition_persists_and_covers_a_moving_cloud() {
    let s = 0.01f32;
    let base = blob::<3>([0.5; 3], 0.09, s, 8);
    let mut dec = Decomposer::new(DecomposeParams::for_spacing(s)).unwrap();
    let mut prev_ids: Option<Vec<i64>> = None;
    for f in 0..8 {
        let frame = rigid_frame(&base, f);
        let d = dec.step(&frame);
        // complete coverage; owners contain their points; members are exact (brute force)
        assert!(
            d.owner.iter().all(|&o| o >= 0),
            "frame {f}: uncovered points"
        );
        for (i, &o) in d.owner.iter().enumerate() {
            let c = d.centers[o as usize];
            assert!(vecn::norm(vecn::sub(frame.pos[i], c)) <= 0.03 * (1.0 + 1e-5));
        }
        for (p, c) in d.centers.iter().enumerate().step_by(7) {
            let want: Vec<i64> = (0..frame.len())
                .filter(|&i| vecn::norm(vecn::sub(frame.pos[i], *c)) <= 0.03)
                .map(|i| i as i64)
                .collect();
            let got = &d.members[d.offsets[p] as usize..d.offsets[p + 1] as usize];
            assert_eq!(got, &want[..]);
        }
        assert!(
            d.centers.len() >= 20,
            "frame {f}: only {} centres",
            d.centers.len()
        );
        eprintln!(
            "frame {f}: {} centres ({} band), {} of {} persisted",
            d.centers.len(),
            d.kinds.iter().filter(|&&k| k == BAND).count(),
            d.persisted,
            d.previous
        );
        if let Some(prev) = &prev_ids {
            let kept = d.patch_ids.iter().filter(|i| prev.contains(i)).count();
            assert!(
                kept as f32 >= 0.9 * prev.len() as f32,
                "frame {f}: {kept} of {} centres persisted",
                prev.len()
            );
            assert_eq!(d.persisted, kept);
        }
        // centres sit on their anchor particles
        for (c, &a) in d.centers.iter().zip(&d.anchors) {
            assert_eq!(*c, frame.pos[frame.find(a).unwrap()]);
        }
        prev_ids = Some(d.patch_ids.clone());
    }
}

#[test]
fn surface_only_decomposition_leaves_the_interior_to_pass_through() {
    let s = 0.01f32;
    let base = blob::<2>([0.5; 2], 0.2, s, 4);
    let p = DecomposeParams {
        surface_only: true,
        ..DecomposeParams::for_spacing(s)
    };
    let d = Decomposer::new(p)
        .unwrap()
        .step(&tracked(base.clone(), [0.0; 2]));
    let uncovered = d.owner.iter().filter(|&&o| o < 0).count();
    assert!(
        uncovered > 0,
        "a disc of radius 20 spacings has an interior"
    );
    for (i, &o) in d.owner.iter().enumerate() {
        if d.surface_distance[i] <= p.band {
            assert!(o >= 0);
        }
    }
    assert!(d.kinds.iter().all(|&k| k == BAND));
}

#[test]
fn bad_settings_and_ids_are_refused() {
    let mut p = DecomposeParams::for_spacing(0.01);
    p.radius = 0.0;
    assert!(Decomposer::<2>::new(p)
        .unwrap_err()
        .to_string()
        .contains("radius"));
    p.radius = -1.0;
    assert!(p.validate().is_err());
    let e = Tracked::<2>::new(vec![[0.0; 2]; 2], vec![[0.0; 2]; 2], Some(vec![3, 3])).unwrap_err();
    assert!(e.to_string().contains("twice"));
}

#[test]
fn target_motion_is_the_displacement_relative_to_the_centre_in_radii() {
    // one pair, 1D, n_max 4 with 2 targets: the first moves 0.1 then 0.3 radii, the second
    // stands still relative to the centre
    let mut y = vec![0f32; 3 * 4];
    (y[0], y[4], y[8]) = (0.5, 0.6, 0.9);
    (y[1], y[5], y[9]) = (-0.2, -0.2, -0.2);
    let p = Pair::<1> {
        x: vec![],
        k: 0,
        y,
        n: 2,
        center: [[0.0]; 3],
        center_vel: [[0.0]; 3],
        input_truncated: false,
        target_truncated: false,
    };
    // displacements {0.1, 0.3, 0, 0}: sorted 0, 0, 0.1, 0.3; the median at index round(1.5) = 2
    let (med, p95) = target_motion(&[&p], 4).unwrap();
    assert!(
        (med - 0.1).abs() < 1e-6 && (p95 - 0.3).abs() < 1e-6,
        "{med} {p95}"
    );
    assert!(target_motion::<1>(&[], 4).is_none());
}
