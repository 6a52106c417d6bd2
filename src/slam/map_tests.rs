//! Tests of the map: covisibility, spanning tree, fusion, erasure invariants (randomised),
//! keyframe database and the BA exporters.

use std::collections::BTreeSet;

use nalgebra::Vector3;

use crate::features::vocabulary::{BowVector, FeatureVector};
use crate::features::KeyPoint;
use crate::geometry::{SE3, SO3};
use crate::problems::ba_types::{GlobalBaOutput, LocalBaOutput};
use crate::rng::SeededRng;
use crate::slam::keyframe::{KeyFrameCamera, KeyFrameData, KeyFrameId, ScalePyramid};
use crate::slam::map::Map;
use crate::slam::map_point::MapPointId;

/// A draw in `0..n` by plain modulo (the sequence these randomised tests were tuned with).
fn draw_below(rng: &mut SeededRng, n: usize) -> usize {
    (rng.next_u64() % n as u64) as usize
}

fn camera() -> KeyFrameCamera {
    KeyFrameCamera {
        fx: 500.0,
        fy: 500.0,
        cx: 320.0,
        cy: 240.0,
        bf: 40.0,
        min_x: 0.0,
        max_x: 640.0,
        min_y: 0.0,
        max_y: 480.0,
    }
}

fn bow_of(words: impl IntoIterator<Item = u32>) -> BowVector {
    let mut bow = BowVector::default();
    for w in words {
        bow.add_weight(w, 1.0);
    }
    bow.normalize_l1();
    bow
}

fn keyframe_data(n: usize, x: f64, words: BowVector, rng: &mut SeededRng) -> KeyFrameData {
    let keypoints = (0..n)
        .map(|i| KeyPoint {
            x: (i % 32) as f32 * 20.0 + 3.0,
            y: (i / 32) as f32 * 15.0 + 2.0,
            size: 31.0,
            angle: 0.0,
            response: 1.0,
            octave: (i % 4) as u8,
        })
        .collect();
    let descriptors = (0..n)
        .map(|_| {
            let mut d = [0u8; 32];
            d.iter_mut().for_each(|b| *b = rng.next_u64() as u8);
            d
        })
        .collect();
    KeyFrameData {
        frame_id: 0,
        timestamp: x,
        pose: SE3::new(SO3::identity(), Vector3::new(-x, 0.0, 0.0)),
        keypoints,
        u_right: (0..n)
            .map(|i| if i % 3 == 0 { 300.0 } else { -1.0 })
            .collect(),
        depth: vec![-1.0; n],
        descriptors,
        bow: words,
        features: FeatureVector::default(),
        camera: camera(),
        pyramid: ScalePyramid::new(8, 1.2),
    }
}

/// Adds a point seen by `views` (keyframe, keypoint index).
fn shared_point(map: &mut Map, views: &[(KeyFrameId, usize)]) -> MapPointId {
    let point = map
        .add_map_point(Vector3::new(0.0, 0.0, 5.0), views[0].0)
        .expect("reference keyframe is in the map");
    for (kf, index) in views {
        map.add_observation(point, *kf, *index)
            .expect("keyframe and index exist");
    }
    point
}

/// Checks every cross-reference of the map; panics naming the broken one.
fn check_invariants(map: &Map) {
    let in_map: BTreeSet<KeyFrameId> = map.keyframes_in_map().into_iter().collect();
    for kf_id in &in_map {
        let kf = map.keyframe(*kf_id).expect("listed keyframe exists");
        for (index, slot) in kf.map_point_matches().iter().enumerate() {
            if let Some(p) = slot {
                let mp = map
                    .map_point(*p)
                    .unwrap_or_else(|_| panic!("{kf_id:?}[{index}] → erased {p:?}"));
                assert_eq!(
                    mp.index_in(*kf_id),
                    Some(index),
                    "{p:?} back-link to {kf_id:?}"
                );
            }
        }
        for (other, w) in kf.connections() {
            assert!(
                in_map.contains(other),
                "{kf_id:?} connected to gone {other:?}"
            );
            assert_eq!(map.keyframe(*other).expect("in map").weight(*kf_id), *w);
        }
        assert_eq!(kf.covisibles().count(), kf.connections().len());
        for e in kf.loop_edges() {
            assert!(in_map.contains(e), "{kf_id:?} loop edge to gone {e:?}");
        }
        if kf_id.0 != 0 {
            let parent = kf
                .parent()
                .unwrap_or_else(|| panic!("{kf_id:?} has no parent"));
            assert!(in_map.contains(&parent), "{kf_id:?} parent {parent:?} gone");
            assert!(map
                .keyframe(parent)
                .expect("in map")
                .children()
                .contains(kf_id));
            // The parent chain reaches the root without cycles.
            let mut current = *kf_id;
            let mut steps = 0;
            while let Some(p) = map.keyframe(current).expect("in map").parent() {
                current = p;
                steps += 1;
                assert!(
                    steps <= in_map.len(),
                    "cycle in the spanning tree at {kf_id:?}"
                );
            }
            assert_eq!(current, KeyFrameId(0));
        }
        for c in kf.children() {
            assert_eq!(
                map.keyframe(*c).expect("child in map").parent(),
                Some(*kf_id)
            );
        }
    }
    for p in map.map_points() {
        let mp = map.map_point(p).expect("listed point exists");
        let mut count = 0;
        for (kf_id, index) in mp.observations() {
            let kf = map
                .keyframe(*kf_id)
                .unwrap_or_else(|_| panic!("{p:?} observed by gone {kf_id:?}"));
            assert_eq!(kf.map_point(*index), Some(p), "{kf_id:?}[{index}] ≠ {p:?}");
            count += if kf.u_right[*index] >= 0.0 { 2 } else { 1 };
        }
        assert_eq!(mp.observation_count(), count, "{p:?} observation count");
        assert!(count > 0, "{p:?} has no observations");
        assert!(mp.observations().contains_key(&mp.reference_keyframe()));
    }
    let stats = map.statistics();
    assert_eq!(stats.keyframes, in_map.len());
}

/// kf0–kf1 share 20 points, kf1–kf2 10, kf0–kf2 5 (points also seen by a third view so they
/// survive: every point is stereo in its first view).
fn triangle_map() -> Map {
    let mut rng = SeededRng::new(1);
    let mut map = Map::new();
    let kfs: Vec<KeyFrameId> = (0..3)
        .map(|i| {
            map.add_keyframe(keyframe_data(200, i as f64, BowVector::default(), &mut rng))
                .expect("consistent data")
        })
        .collect();
    let mut next = [0usize; 3];
    let mut take = |k: usize| {
        // stereo keypoints are the multiples of 3
        let i = next[k] * 3;
        next[k] += 1;
        i
    };
    for (a, b, n) in [(0, 1, 20), (1, 2, 10), (0, 2, 5)] {
        for _ in 0..n {
            let views = [(kfs[a], take(a)), (kfs[b], take(b))];
            shared_point(&mut map, &views);
        }
    }
    for k in &kfs {
        map.update_connections(*k).expect("in map");
    }
    map
}

#[test]
fn covisibility_weights_and_threshold_rule() {
    let map = triangle_map();
    let (k0, k1, k2) = (KeyFrameId(0), KeyFrameId(1), KeyFrameId(2));
    let kf0 = map.keyframe(k0).expect("kf0");
    let kf1 = map.keyframe(k1).expect("kf1");
    let kf2 = map.keyframe(k2).expect("kf2");
    // kf1: 20 with kf0 kept; the 10 with kf2 is below 15, but kf2's own update (no edge
    // ≥ 15, so its single best) added kf2 → kf1 with weight 10 on both sides.
    assert_eq!(kf1.best_covisibles(5), vec![k0, k2]);
    assert_eq!(kf1.weight(k0), 20);
    assert_eq!(kf1.weight(k2), 10);
    // kf2: nothing ≥ 15, so only the single best (kf1, 10).
    assert_eq!(kf2.connections().len(), 1);
    assert_eq!(kf2.weight(k1), 10);
    // kf0: kf1 (20) kept, kf2 (5) dropped.
    assert_eq!(kf0.best_covisibles(5), vec![k0, k1][1..].to_vec());
    assert_eq!(kf1.covisibles_by_weight(20), vec![k0]);
    assert_eq!(kf1.covisibles_by_weight(10), vec![k0, k2]);
    assert!(kf1.covisibles_by_weight(21).is_empty());
    // Spanning tree: kf1 under kf0, kf2 under kf1.
    assert_eq!(kf1.parent(), Some(k0));
    assert_eq!(kf2.parent(), Some(k1));
    assert!(kf0.parent().is_none());
    check_invariants(&map);
}

#[test]
fn ordered_covisibles_sorted_by_weight() {
    let mut map = triangle_map();
    // Add 30 more kf0–kf2 points: kf2 now has kf0 (35) ≥ 15 and kf1 (10) < 15.
    let mut rng = SeededRng::new(2);
    let _ = &mut rng;
    for i in 0..30 {
        shared_point(
            &mut map,
            &[(KeyFrameId(0), 100 + i), (KeyFrameId(2), 100 + i)],
        );
    }
    // The two mono views make count 2 → such points would be erased on any erase; fine here.
    map.update_connections(KeyFrameId(2)).expect("in map");
    map.update_connections(KeyFrameId(0)).expect("in map");
    let kf0 = map.keyframe(KeyFrameId(0)).expect("kf0");
    assert_eq!(kf0.best_covisibles(2), vec![KeyFrameId(2), KeyFrameId(1)]);
    assert_eq!(kf0.weight(KeyFrameId(2)), 35);
    let kf2 = map.keyframe(KeyFrameId(2)).expect("kf2");
    assert_eq!(kf2.best_covisibles(3), vec![KeyFrameId(0)]);
    assert!(
        map.keyframe(KeyFrameId(1))
            .expect("kf1")
            .weight(KeyFrameId(2))
            == 0
    );
    // Parent chosen at the first connection is kept.
    assert_eq!(kf2.parent(), Some(KeyFrameId(1)));
}

#[test]
fn bad_keyframe_reparents_children_and_keeps_a_tree() {
    let mut map = triangle_map();
    assert!(map.set_bad_keyframe(KeyFrameId(1)).expect("in map"));
    assert!(map.keyframe(KeyFrameId(1)).is_err());
    assert!(map.keyframe_any(KeyFrameId(1)).expect("kept").is_bad());
    let kf2 = map.keyframe(KeyFrameId(2)).expect("kf2");
    assert_eq!(kf2.parent(), Some(KeyFrameId(0)));
    assert!(map
        .keyframe_any(KeyFrameId(1))
        .expect("kept")
        .pose_relative_to_parent()
        .is_some());
    // The root cannot be erased.
    assert!(!map.set_bad_keyframe(KeyFrameId(0)).expect("in map"));
    check_invariants(&map);
}

#[test]
fn protected_keyframe_is_erased_when_released() {
    let mut map = triangle_map();
    map.set_not_erase(KeyFrameId(2)).expect("in map");
    assert!(!map.set_bad_keyframe(KeyFrameId(2)).expect("in map"));
    assert!(map.keyframe(KeyFrameId(2)).is_ok());
    map.set_erase(KeyFrameId(2)).expect("in map");
    assert!(map.keyframe(KeyFrameId(2)).is_err());
    check_invariants(&map);
}

#[test]
fn fusion_moves_observations_and_counters() {
    let mut rng = SeededRng::new(3);
    let mut map = Map::new();
    let k: Vec<KeyFrameId> = (0..3)
        .map(|i| {
            map.add_keyframe(keyframe_data(50, i as f64, BowVector::default(), &mut rng))
                .expect("consistent")
        })
        .collect();
    // a: kf0[0], kf1[3]; b: kf1[6], kf2[9] (all stereo → counts 4).
    let a = shared_point(&mut map, &[(k[0], 0), (k[1], 3)]);
    let b = shared_point(&mut map, &[(k[1], 6), (k[2], 9)]);
    for kf in &k {
        map.update_connections(*kf).expect("in map");
    }
    map.map_point_mut(a).expect("a").increase_found(4);
    map.map_point_mut(a).expect("a").increase_visible(7);
    map.replace_map_point(a, b).expect("both in map");
    assert!(map.is_point_bad(a));
    assert_eq!(map.replaced(a), Some(b));
    let mp = map.map_point(b).expect("b");
    assert_eq!(mp.index_in(k[0]), Some(0));
    // kf1 already saw b at 6: its old slot for a is cleared, b keeps index 6.
    assert_eq!(mp.index_in(k[1]), Some(6));
    assert_eq!(map.keyframe(k[1]).expect("kf1").map_point(3), None);
    assert_eq!(mp.observation_count(), 6);
    assert_eq!(mp.found(), 1 + 5);
    assert_eq!(mp.visible(), 1 + 8);
    // The descriptor is one of the observations'.
    let candidates: Vec<_> = mp
        .observations()
        .iter()
        .map(|(kf, i)| map.keyframe(*kf).expect("kf").descriptors[*i])
        .collect();
    assert!(candidates.contains(&mp.descriptor));
    check_invariants(&map);
}

#[test]
fn randomised_operations_keep_all_invariants() {
    for seed in 0..6u64 {
        let mut rng = SeededRng::new(seed * 7919 + 11);
        let mut map = Map::new();
        let n = 150;
        let root = map
            .add_keyframe(keyframe_data(n, 0.0, bow_of([1, 2, 3]), &mut rng))
            .expect("consistent");
        let free_slots = |map: &Map, kf: KeyFrameId| -> Vec<usize> {
            let kf = map.keyframe(kf).expect("in map");
            (0..kf.len())
                .filter(|i| kf.map_point(*i).is_none())
                .collect()
        };
        let _ = root;
        let mut x = 1.0;
        let mut erased_keyframes = 0;
        let mut fusions = 0;
        for step in 0..120 {
            let kfs = map.keyframes_in_map();
            let points = map.map_points();
            match draw_below(&mut rng, 10) {
                0..=3 => {
                    let words = (0..5).map(|_| draw_below(&mut rng, 40) as u32);
                    let bow = bow_of(words);
                    let new = map
                        .add_keyframe(keyframe_data(n, x, bow, &mut rng))
                        .expect("consistent");
                    x += 1.0;
                    let anchor = kfs[draw_below(&mut rng, kfs.len())];
                    let anchor_points: Vec<MapPointId> = map
                        .keyframe(anchor)
                        .expect("in map")
                        .map_point_matches()
                        .iter()
                        .flatten()
                        .copied()
                        .collect();
                    let mut slots = free_slots(&map, new);
                    for p in anchor_points.iter().take(25) {
                        if let Some(s) = slots.pop() {
                            map.add_observation(*p, new, s).expect("valid");
                        }
                    }
                    let mut anchor_slots = free_slots(&map, anchor);
                    for _ in 0..20 {
                        let (Some(sa), Some(sn)) = (anchor_slots.pop(), slots.pop()) else {
                            break;
                        };
                        shared_point(&mut map, &[(anchor, sa), (new, sn)]);
                    }
                    map.update_connections(new).expect("in map");
                    map.update_connections(anchor).expect("in map");
                    if draw_below(&mut rng, 2) == 0 {
                        map.add_to_database(new).expect("in map");
                    }
                }
                4 | 5 => {
                    let victim = kfs[draw_below(&mut rng, kfs.len())];
                    let before = map.keyframe_count();
                    if draw_below(&mut rng, 4) == 0 {
                        map.set_not_erase(victim).expect("in map");
                        map.set_bad_keyframe(victim).expect("in map");
                        map.set_erase(victim).expect("in map");
                    } else {
                        map.set_bad_keyframe(victim).expect("in map");
                    }
                    erased_keyframes += before - map.keyframe_count();
                }
                6 if points.len() >= 2 => {
                    let a = points[draw_below(&mut rng, points.len())];
                    let b = points[draw_below(&mut rng, points.len())];
                    map.replace_map_point(a, b).expect("in map");
                    fusions += usize::from(a != b);
                }
                7 if !points.is_empty() => {
                    let p = points[draw_below(&mut rng, points.len())];
                    let obs: Vec<KeyFrameId> = map
                        .map_point(p)
                        .expect("in map")
                        .observations()
                        .keys()
                        .copied()
                        .collect();
                    map.erase_observation(p, obs[draw_below(&mut rng, obs.len())])
                        .expect("in map");
                }
                8 if !points.is_empty() => {
                    map.erase_map_point(points[draw_below(&mut rng, points.len())])
                        .expect("in map");
                }
                _ if kfs.len() >= 2 => {
                    let a = kfs[draw_below(&mut rng, kfs.len())];
                    let b = kfs[draw_below(&mut rng, kfs.len())];
                    if a != b {
                        map.add_loop_edge(a, b).expect("in map");
                    }
                }
                _ => {}
            }
            check_invariants(&map);
            for kf in map.keyframes_in_map() {
                let _ = map.detect_loop_candidates(kf, 0.0).expect("in map");
            }
            assert!(
                map.database().len() <= map.keyframe_count(),
                "seed {seed} step {step}: database holds erased keyframes"
            );
        }
        assert!(
            map.keyframe_count() > 3,
            "seed {seed}: test exercised too little"
        );
        assert!(
            erased_keyframes > 3,
            "seed {seed}: only {erased_keyframes} erased"
        );
        assert!(fusions > 3, "seed {seed}: only {fusions} fusions");
    }
}

#[test]
fn database_finds_the_planted_loop_keyframe() {
    let mut rng = SeededRng::new(5);
    let mut map = Map::new();
    // Distractors with their own words, the loop keyframe sharing most words with the query.
    for i in 0..8u32 {
        let words = (0..40).map(|w| 1000 + 100 * i + w);
        let kf = map
            .add_keyframe(keyframe_data(10, f64::from(i), bow_of(words), &mut rng))
            .expect("consistent");
        map.add_to_database(kf).expect("in map");
    }
    let loop_kf = map
        .add_keyframe(keyframe_data(10, 9.0, bow_of(0..50), &mut rng))
        .expect("consistent");
    map.add_to_database(loop_kf).expect("in map");
    // A weak match sharing 10 words with the query.
    let weak = map
        .add_keyframe(keyframe_data(
            10,
            10.0,
            bow_of((40..50).chain(500..540)),
            &mut rng,
        ))
        .expect("consistent");
    map.add_to_database(weak).expect("in map");
    let query = map
        .add_keyframe(keyframe_data(
            10,
            11.0,
            bow_of((3..50).chain(900..903)),
            &mut rng,
        ))
        .expect("consistent");
    let candidates = map.detect_loop_candidates(query, 0.05).expect("in map");
    assert_eq!(candidates, vec![loop_kf]);
    let reloc = map.detect_relocalization_candidates(&bow_of(0..45));
    assert_eq!(reloc, vec![loop_kf]);
    // A score threshold above the loop score leaves nothing.
    assert!(map
        .detect_loop_candidates(query, 0.99)
        .expect("in map")
        .is_empty());
    // Erased keyframes leave the database.
    map.set_bad_keyframe(loop_kf).expect("in map");
    assert!(!map.database().contains(loop_kf));
    assert!(!map
        .detect_loop_candidates(query, 0.0)
        .expect("in map")
        .contains(&loop_kf));
}

#[test]
fn local_ba_input_sets_and_round_trip() {
    let mut map = triangle_map();
    // kf3 shares 16 points with kf2 only; kf1 observes 5 of them too.
    let mut rng = SeededRng::new(9);
    let k3 = map
        .add_keyframe(keyframe_data(200, 3.0, BowVector::default(), &mut rng))
        .expect("consistent");
    for i in 0..16 {
        let mut views = vec![(KeyFrameId(2), 150 + i), (k3, i * 3)];
        if i < 5 {
            views.push((KeyFrameId(1), 150 + i));
        }
        shared_point(&mut map, &views);
    }
    for k in map.keyframes_in_map() {
        map.update_connections(k).expect("in map");
    }
    let (input, mapping) = map.local_ba_input(k3).expect("in map");
    assert_eq!(mapping.keyframes[..2], [k3, KeyFrameId(2)]);
    assert!(!input.fix_first_keyframe);
    // Local points: those of kf3 and kf2 (16 + 10 + 5); fixed keyframes: kf1 and kf0.
    assert_eq!(mapping.points.len(), 31);
    assert_eq!(mapping.keyframes[2..], [KeyFrameId(0), KeyFrameId(1)]);
    assert_eq!(input.scene.fixed_keyframes, vec![2, 3]);
    let expected_obs: usize = mapping
        .points
        .iter()
        .map(|p| map.map_point(*p).expect("in map").observations().len())
        .sum();
    assert_eq!(input.scene.observations.len(), expected_obs);
    // Round trip: move the free poses and the points, erase one observation.
    let mut keyframes = input.scene.keyframes.clone();
    keyframes[0][0] += 0.5;
    keyframes[2][0] += 9.0; // fixed: must be ignored
    let points: Vec<[f64; 3]> = input
        .scene
        .points
        .iter()
        .map(|p| [p[0], p[1], p[2] + 1.0])
        .collect();
    let victim = input.scene.observations[0];
    let output = LocalBaOutput {
        keyframes,
        points,
        outliers: vec![false; input.scene.observations.len()],
        erase: vec![(victim.keyframe, victim.point)],
    };
    let fixed_before = *map.keyframe(KeyFrameId(0)).expect("kf0").pose();
    map.apply_local_ba_output(&mapping, &output).expect("fits");
    let kf3 = map.keyframe(k3).expect("kf3");
    assert!((kf3.pose().translation().x - (-3.0 + 0.5)).abs() < 1e-12);
    assert_eq!(
        *map.keyframe(KeyFrameId(0)).expect("kf0").pose(),
        fixed_before
    );
    let victim_point = mapping.points[victim.point];
    if let Ok(mp) = map.map_point(victim_point) {
        assert!(mp.index_in(mapping.keyframes[victim.keyframe]).is_none());
    }
    let survivor = mapping.points[1];
    assert!((map.map_point(survivor).expect("kept").position.z - 6.0).abs() < 1e-12);
    check_invariants(&map);
    // A malformed output is an error, not a panic.
    let mut short = output.clone();
    short.points.pop();
    assert!(map.apply_local_ba_output(&mapping, &short).is_err());
}

#[test]
fn local_ba_puts_the_root_first_and_global_ba_fixes_it() {
    let mut map = triangle_map();
    let (input, mapping) = map.local_ba_input(KeyFrameId(1)).expect("in map");
    assert_eq!(mapping.keyframes[0], KeyFrameId(0));
    assert!(input.fix_first_keyframe);
    let (global, gmap) = map.global_ba_input(true, 20).expect("map");
    assert_eq!(
        gmap.keyframes,
        vec![KeyFrameId(0), KeyFrameId(1), KeyFrameId(2)]
    );
    assert_eq!(global.scene.fixed_keyframes, vec![0]);
    assert_eq!(
        global.scene.observations.len(),
        map.statistics().observations
    );
    let mut keyframes = global.scene.keyframes.clone();
    keyframes[0][1] += 1.0;
    keyframes[2][1] += 1.0;
    let output = GlobalBaOutput {
        keyframes,
        points: global.scene.points.clone(),
        optimized_points: vec![true; global.scene.points.len()],
    };
    map.apply_global_ba_output(&gmap, &output).expect("fits");
    assert_eq!(
        map.keyframe(KeyFrameId(0))
            .expect("kf0")
            .pose()
            .translation()
            .y,
        0.0
    );
    assert_eq!(
        map.keyframe(KeyFrameId(2))
            .expect("kf2")
            .pose()
            .translation()
            .y,
        1.0
    );
    check_invariants(&map);
}

#[test]
fn features_in_area_and_predict_scale() {
    let mut rng = SeededRng::new(4);
    let mut map = Map::new();
    let k = map
        .add_keyframe(keyframe_data(64, 0.0, BowVector::default(), &mut rng))
        .expect("consistent");
    let kf = map.keyframe(k).expect("kf");
    // Keypoint 1 is at (23, 2), keypoint 33 at (23, 17); levels 1 and 1.
    let mut found = kf.features_in_area(23.0, 10.0, 9.0, 0, None);
    found.sort_unstable();
    assert_eq!(found, vec![1, 33]);
    assert_eq!(
        kf.features_in_area(23.0, 10.0, 9.0, 2, None),
        Vec::<usize>::new()
    );
    let brute: Vec<usize> = (0..64)
        .filter(|i| {
            let p = kf.keypoints[*i];
            (f64::from(p.x) - 300.0).abs() < 50.0 && (f64::from(p.y) - 20.0).abs() < 50.0
        })
        .collect();
    let mut grid = kf.features_in_area(300.0, 20.0, 50.0, 0, None);
    grid.sort_unstable();
    assert_eq!(grid, brute);
    // predict_scale: at the max distance level 0; farther → 0; 1.2× closer → level 1.
    let views = [(k, 0), (k, 3)];
    let p = map
        .add_map_point(Vector3::new(0.0, 0.0, 5.0), k)
        .expect("kf");
    map.add_observation(p, views[0].0, views[0].1)
        .expect("valid");
    map.update_normal_and_depth(p).expect("p");
    let mp = map.map_point(p).expect("p");
    let pyramid = &map.keyframe(k).expect("kf").pyramid;
    assert!((mp.max_distance_invariance() - 1.2 * 5.0).abs() < 1e-9);
    assert_eq!(mp.predict_scale(5.0, pyramid), 0);
    assert_eq!(mp.predict_scale(5.0 / 1.1, pyramid), 1);
    assert_eq!(mp.predict_scale(5.0 / 1.3, pyramid), 2);
    assert_eq!(mp.predict_scale(1e-6, pyramid), 7);
    assert!((mp.normal - Vector3::new(0.0, 0.0, 1.0)).norm() < 1e-12);
}

#[test]
fn reparenting_prefers_the_strongest_link_to_a_candidate() {
    let mut rng = SeededRng::new(21);
    let mut map = Map::new();
    let k: Vec<KeyFrameId> = (0..4)
        .map(|i| {
            map.add_keyframe(keyframe_data(300, i as f64, BowVector::default(), &mut rng))
                .expect("consistent")
        })
        .collect();
    let mut next = [0usize; 4];
    let mut link = |map: &mut Map, a: usize, b: usize, n: usize| {
        for _ in 0..n {
            let views = [(k[a], next[a]), (k[b], next[b])];
            next[a] += 1;
            next[b] += 1;
            shared_point(map, &views);
        }
    };
    link(&mut map, 0, 1, 20);
    map.update_connections(k[1]).expect("in map");
    link(&mut map, 1, 2, 40);
    link(&mut map, 0, 2, 20);
    map.update_connections(k[2]).expect("in map");
    link(&mut map, 1, 3, 50);
    link(&mut map, 2, 3, 30);
    map.update_connections(k[3]).expect("in map");
    assert_eq!(map.keyframe(k[2]).expect("kf2").parent(), Some(k[1]));
    assert_eq!(map.keyframe(k[3]).expect("kf3").parent(), Some(k[1]));
    assert!(map.set_bad_keyframe(k[1]).expect("in map"));
    // kf2 joins the old parent kf0 (weight 20); kf3 then prefers candidate kf2 (30) over
    // falling back to kf0.
    assert_eq!(map.keyframe(k[2]).expect("kf2").parent(), Some(k[0]));
    assert_eq!(map.keyframe(k[3]).expect("kf3").parent(), Some(k[2]));
    let root_children: Vec<_> = map
        .keyframe(k[0])
        .expect("kf0")
        .children()
        .iter()
        .copied()
        .collect();
    assert_eq!(root_children, vec![k[2]]);
    check_invariants(&map);
}
