//! The racetrack environment end to end: check_env in every observation mode, the physics in
//! the R 15 m hairpin, the reference driver against the friction it assumes, lap counting,
//! contexts and the reward terms.

#![allow(clippy::unwrap_used)]

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sacmoe_core::check::{check_env, Outcome};
use sacmoe_core::config::{RacetrackObservation, RacetrackOptions};
use sacmoe_core::env::{Context, Env, ResetOptions};
use sacmoe_core::wrappers::standard;
use sacmoe_envs::contexts::mode_at;
use sacmoe_envs::racetrack::driver::{drive_episode, Driver};
use sacmoe_envs::racetrack::env::{RaceState, DT};
use sacmoe_envs::racetrack::regions::resolve;
use sacmoe_envs::racetrack::vehicle::VehicleState;
use sacmoe_envs::racetrack::{Racetrack, TrackId};

fn opts(observation: RacetrackObservation, contexts: &str) -> RacetrackOptions {
    RacetrackOptions { observation, contexts: contexts.into(), ..Default::default() }
}

fn env(id: TrackId, contexts: &str) -> Racetrack {
    Racetrack::new(id, &opts(RacetrackObservation::GridState, contexts)).unwrap()
}

/// A context of `set` drawn with `seed`.
fn context(env: &Racetrack, set: &str, seed: u64) -> Context {
    resolve(set, env.track()).unwrap().draw(Some(seed as usize), &mut ChaCha8Rng::seed_from_u64(seed))
}

#[test]
fn check_env_passes_for_both_tracks_and_all_observation_modes() {
    for id in [TrackId::Track1, TrackId::Track2] {
        for (mode, dim) in [
            (RacetrackObservation::GridState, 294),
            (RacetrackObservation::Grid, 288),
            (RacetrackObservation::State, 14),
        ] {
            let o = opts(mode, "");
            let make = || standard(Racetrack::new(id, &o).unwrap(), None);
            assert_eq!(make().observation_space().dim(), dim);
            for c in check_env(&make, &ResetOptions::default()) {
                assert!(!matches!(c.outcome, Outcome::Fail(_)), "{id:?} {mode:?}: {}: {:?}", c.name, c.outcome);
            }
        }
    }
}

#[test]
fn reward_is_the_sum_of_its_terms_and_the_mode_is_the_region_under_the_car() {
    let mut e = env(TrackId::Track1, "track1-eval:LMH");
    let ctx = context(&e, "track1-eval:LMH", 4);
    let mut driver = Driver::new(&e, 0.3);
    e.reset(Some(1), &ResetOptions { context: Some(ctx.clone()) }).unwrap();
    let mut seen = Vec::new();
    for _ in 0..250 {
        let step = e.step(&driver.act(&e)).unwrap();
        assert_eq!(step.reward, step.info.terms.iter().sum::<f64>());
        let st = e.state().unwrap();
        assert_eq!(step.info.mode, Some(mode_at(&ctx.segments, st.s)));
        assert_eq!(step.info.context_id, Some(ctx.id));
        seen.push(step.info.mode.unwrap());
        if step.terminated {
            break;
        }
    }
    seen.sort_by(f64::total_cmp);
    seen.dedup();
    assert!(seen.len() >= 3, "a lap crosses several regions: {seen:?}");
}

#[test]
fn starts_on_a_b_in_a_random_lane_at_10_m_per_s() {
    let mut e = env(TrackId::Track2, "");
    let mut lanes = [0; 3];
    for seed in 0..60 {
        e.reset(Some(seed), &ResetOptions::default()).unwrap();
        let car = e.state().unwrap().car;
        assert_eq!(car.vx, 10.0);
        let lane = (0..3).find(|&k| e.track().lanes[k].local([car.x, car.y]).1.abs() < 1e-6).unwrap();
        lanes[lane] += 1;
        let (s, _) = e.track().lanes[lane].local([car.x, car.y]);
        assert!((20.0..50.0).contains(&s), "offset {s}");
    }
    assert!(lanes.iter().all(|&n| n > 5), "every lane is used: {lanes:?}");
}

#[test]
fn default_contexts_are_the_nine_training_contexts() {
    let mut e = env(TrackId::Track1, "");
    let mut ids = std::collections::BTreeSet::new();
    for seed in 0..200 {
        let (_, info) = e.reset(Some(seed), &ResetOptions::default()).unwrap();
        ids.insert(info.context_id.unwrap());
    }
    assert_eq!(ids.into_iter().collect::<Vec<_>>(), (0..9).collect::<Vec<_>>());
}

/// Drives the hairpin d-e (R 15 m, lane 0) at a steady 10 m/s from the end of c-d; returns
/// whether the car crashed and its largest lateral offset.
fn hairpin(mu: f64) -> (bool, f64) {
    let mut e = env(TrackId::Track1, &format!("uniform:{mu}"));
    e.reset(Some(0), &ResetOptions::default()).unwrap();
    let lane = &e.track().lanes[0];
    let s0 = lane.piece_start(3) - 4.0;
    let p = lane.position(s0, 0.0);
    e.place(VehicleState { x: p[0], y: p[1], yaw: lane.heading(s0), vx: 10.0, ..Default::default() });
    let mut driver = Driver::new(&e, mu);
    driver.fixed_speed = Some(10.0);
    let mut worst: f64 = 0.0;
    // 47 m of arc at 10 m/s: 25 steps get through it.
    for _ in 0..25 {
        let step = e.step(&driver.act(&e)).unwrap();
        let car = e.state().unwrap().car;
        worst = worst.max(e.track().lanes[0].local([car.x, car.y]).1.abs());
        if step.terminated {
            return (true, worst);
        }
    }
    (false, worst)
}

#[test]
fn the_r15_hairpin_at_10_m_per_s_holds_on_dry_asphalt_and_slides_off_at_mu_0_3() {
    let (crashed, worst) = hairpin(1.0);
    assert!(!crashed && worst < 1.0, "mu 1.0: crashed {crashed}, off the centre line by up to {worst:.2} m");
    let (crashed, worst) = hairpin(0.3);
    assert!(crashed, "mu 0.3: held the lane (off the centre line by up to {worst:.2} m)");
}

#[test]
fn reference_driver_laps_when_right_about_friction_and_crashes_when_wrong() {
    let mut e = env(TrackId::Track1, "");
    let episodes = 6;
    let run = |e: &mut Racetrack, set: &str, assumed: f64| -> Vec<(usize, bool)> {
        let mut d = Driver::new(e, assumed);
        (0..episodes)
            .map(|k| {
                let ctx = context(e, set, k);
                let ep = drive_episode(e, &mut d, 100 + k, Some(ctx)).unwrap();
                (ep.laps, ep.crashed)
            })
            .collect()
    };
    let h = run(&mut e, "track1-eval:H", 1.0);
    assert!(h.iter().all(|&(laps, crashed)| laps >= 1 && !crashed), "assumed 1.0 on H: {h:?}");
    let l = run(&mut e, "track1-eval:L", 1.0);
    assert!(l.iter().filter(|r| r.1).count() * 2 > episodes as usize, "assumed 1.0 on L: {l:?}");
    let safe = run(&mut e, "track1-eval:L", 0.3);
    assert!(safe.iter().all(|r| !r.1), "assumed 0.3 on L: {safe:?}");
    // Track 2 too.
    let mut e2 = env(TrackId::Track2, "");
    let h2 = run(&mut e2, "track2-eval:H", 1.0);
    assert!(h2.iter().all(|&(laps, crashed)| laps >= 1 && !crashed), "Track 2, assumed 1.0 on H: {h2:?}");
}

#[test]
fn a_scripted_run_across_the_line_counts_one_lap_with_the_right_time() {
    let mut e = env(TrackId::Track1, "uniform:1.0");
    e.reset(Some(0), &ResetOptions::default()).unwrap();
    let lap = e.track().lanes[0].length();
    // On the straight a-b in lane 0 at 10 m/s, 3 m short of a full lap, 40 s into the
    // episode, the previous lap ended at 10 s.
    let lane = &e.track().lanes[0];
    let s = 20.0;
    let p = lane.position(s, 0.0);
    let car = VehicleState { x: p[0], y: p[1], yaw: lane.heading(s), vx: 10.0, ..Default::default() };
    let st = e.state_mut().unwrap();
    *st = RaceState {
        car,
        s,
        hint: 0,
        progress: lap - 3.0,
        time: 40.0,
        last_lap_at: 10.0,
        lap_times: vec![30.0; 0],
        ..st.clone()
    };
    // Coasting (no throttle, no steering) keeps 10 m/s: 2 m per step.
    e.step(&[0.0, 0.0]).unwrap();
    assert!(e.state().unwrap().lap_times.is_empty(), "1 m short after one step");
    e.step(&[0.0, 0.0]).unwrap();
    let st = e.state().unwrap();
    assert_eq!(st.lap_times.len(), 1);
    // The line is crossed halfway through the second step: at 40 + 0.2 + 0.1 s.
    assert!((st.lap_times[0] - 30.3).abs() < 1e-6, "lap time {}", st.lap_times[0]);
    assert!((st.time - (40.0 + 2.0 * DT)).abs() < 1e-9);
    for _ in 0..10 {
        e.step(&[0.0, 0.0]).unwrap();
    }
    let metrics = e.episode_metrics();
    let get = |name: &str| metrics.iter().find(|m| m.0 == name).map(|m| m.1);
    assert_eq!(get("laps"), Some(1.0));
    assert!((get("lap_time").unwrap() - 30.3).abs() < 1e-6);
    assert_eq!(get("crashed"), Some(0.0));
}

#[test]
fn friction_changes_the_dynamics_and_the_same_actions_replay_exactly() {
    let drive = |mu: f64| {
        let mut e = env(TrackId::Track1, &format!("uniform:{mu}"));
        e.reset(Some(3), &ResetOptions::default()).unwrap();
        let mut out = Vec::new();
        for k in 0..30 {
            // Full throttle, then a hard left at speed.
            let a = if k < 15 { [1.0, 0.0] } else { [0.3, 0.8] };
            e.step(&a).unwrap();
            out.push(e.state().unwrap().car);
        }
        out
    };
    let (a, b, c) = (drive(1.0), drive(1.0), drive(0.3));
    assert_eq!(a, b, "bit-identical for the same seed and actions");
    let last = |v: &[VehicleState]| v.last().map(|c| (c.x, c.y, c.yaw)).unwrap();
    let (pa, pc) = (last(&a), last(&c));
    assert!((pa.0 - pc.0).hypot(pa.1 - pc.1) > 2.0, "mu 0.3 and 1.0 end {pa:?} vs {pc:?}");
}

#[test]
fn a_context_with_bad_friction_is_refused() {
    let mut e = env(TrackId::Track1, "");
    let mut ctx = context(&e, "track1-train", 0);
    for bad in [0.0, 2.5, 1e30, f64::NAN] {
        ctx.segments[0].mode = bad;
        let err = e.reset(Some(0), &ResetOptions { context: Some(ctx.clone()) }).unwrap_err().to_string();
        assert!(err.contains("outside the models' range (0, 2]"), "{err}");
    }
    let err = Racetrack::new(TrackId::Track1, &opts(RacetrackObservation::Grid, "track1-eval:Q")).err().unwrap();
    assert!(err.to_string().contains("track1-eval:LMH"), "{err}");
}

#[test]
fn the_shipped_layout_example_is_valid_for_track1() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/contexts/track1-example.toml");
    let e = env(TrackId::Track1, path);
    assert_eq!(e.contexts().len(), Some(2));
    let c = e.contexts().episode_context(0, 0);
    assert_eq!(mode_at(&c.segments, 120.0), 0.2);
    assert_eq!(mode_at(&c.segments, 10.0), 1.0);
}

#[test]
fn a_reused_driver_drives_each_episode_as_a_fresh_one() {
    // Regression: the driver's piece hint from the end of one episode once matched another
    // stretch of the track at the start of the next.
    let mut e = env(TrackId::Track1, "track1-eval:H");
    let mut reused = Driver::new(&e, 0.5);
    for k in 0..12 {
        let ctx = e.contexts().episode_context(7, k);
        let a = drive_episode(&mut e, &mut reused, 50 + k as u64, Some(ctx.clone())).unwrap();
        let mut fresh = Driver::new(&e, 0.5);
        let b = drive_episode(&mut e, &mut fresh, 50 + k as u64, Some(ctx)).unwrap();
        assert_eq!((a.steps, a.crashed, &a.path), (b.steps, b.crashed, &b.path), "episode {k}");
    }
}

#[test]
fn the_discounted_return_of_an_episode_is_its_rewards_discounted() {
    let mut e = env(TrackId::Track1, "track1-eval:LMH");
    let mut driver = Driver::new(&e, 0.5);
    let ep = drive_episode(&mut e, &mut driver, 3, None).unwrap();
    assert_eq!(ep.rewards.len(), ep.steps);
    assert!((ep.discounted_return(1.0) - ep.ret).abs() < 1e-9);
    assert_eq!(ep.discounted_return(0.0), ep.rewards[0]);
    let by_hand: f64 = ep.rewards.iter().enumerate().map(|(t, r)| 0.9f64.powi(t as i32) * r).sum();
    assert!((ep.discounted_return(0.9) - by_hand).abs() < 1e-9);
}

#[test]
fn the_oracle_and_sensing_plans_reduce_to_fixed_plans_on_one_friction() {
    use sacmoe_envs::racetrack::driver::Plan;
    let lap_time = |plan: Option<Plan>, mu: f64, surface: &str| {
        let mut e = env(TrackId::Track1, surface);
        let mut d = match plan {
            Some(p) => Driver::with_plan(&e, p),
            None => Driver::new(&e, mu),
        };
        let ctx = e.contexts().episode_context(0, 0);
        let ep = drive_episode(&mut e, &mut d, 11, Some(ctx)).unwrap();
        assert!(!ep.crashed && !ep.lap_times.is_empty(), "{plan:?} {mu} {surface}: {ep:?}");
        ep.lap_times[0]
    };
    // Knowing mu = 0.5 everywhere is planning for 0.5 (the friction-circle braking changes
    // nothing on a single friction but the last digits).
    let (oracle, fixed) = (lap_time(Some(Plan::Oracle), 0.0, "uniform:0.5"), lap_time(None, 0.5, "uniform:0.5"));
    assert!((oracle - fixed).abs() < 0.02 * fixed, "oracle {oracle} s, fixed {fixed} s");
    // Trusting its grip 0 m ahead on dry asphalt, the sensing plan drives the worst case.
    let sensing = lap_time(Some(Plan::Sensing { worst: 0.3, horizon_m: 0.0 }), 0.0, "uniform:1.0");
    let cautious = lap_time(None, 0.3, "uniform:1.0");
    assert!((sensing - cautious).abs() < 0.03 * cautious, "sensing {sensing} s, fixed 0.3 {cautious} s");
    // A longer horizon is faster on asphalt.
    let trusting = lap_time(Some(Plan::Sensing { worst: 0.3, horizon_m: 10.0 }), 0.0, "uniform:1.0");
    assert!(trusting < 0.8 * sensing, "{trusting} s against {sensing} s");
}
