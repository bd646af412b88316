//! Walker2d on MuJoCo (needs the `mujoco` feature; the README's test command builds with it):
//! equivalence with Gymnasium's Walker2d-v5 on the stock floor, friction tiles that change the
//! dynamics, check_env, determinism, reward terms, contexts and state save / load.

#![cfg(feature = "mujoco")]
#![allow(clippy::unwrap_used)]

use sacmoe_core::check::{check_env, Outcome};
use sacmoe_core::config::{Walker2dFloor, Walker2dOptions};
use sacmoe_core::env::{Context, Env, ResetOptions, Segment};
use sacmoe_core::wrappers::standard;
use sacmoe_envs::walker2d::{Walker2d, FLOOR_EXTENT};

fn walker(floor: Walker2dFloor, contexts: &str) -> Walker2d {
    let opts = Walker2dOptions { floor, contexts: contexts.into(), ..Default::default() };
    Walker2d::new(&opts).unwrap()
}

fn uniform(mu: f64) -> ResetOptions {
    ResetOptions {
        context: Some(Context {
            id: 0,
            segments: vec![Segment { start: FLOOR_EXTENT.0, end: FLOOR_EXTENT.1, mode: mu }],
        }),
    }
}

/// The fixture's controller (tests/fixtures/record_walker2d.py), computed from the state:
/// a PD hold of the joints plus a sinusoid, in f32.
fn pd_wave(t: usize, qpos: &[f64], qvel: &[f64]) -> Vec<f32> {
    (0..6)
        .map(|j| {
            let wave = 0.4 * (0.2 * t as f64 + 0.9 * j as f64).sin();
            (-2.0 * qpos[3 + j] - 0.1 * qvel[3 + j] + wave).clamp(-1.0, 1.0) as f32
        })
        .collect()
}

#[test]
fn matches_gymnasium_walker2d_v5_on_the_stock_floor() {
    let fixture: serde_json::Value = serde_json::from_str(include_str!("fixtures/walker2d_v5_gymnasium.json")).unwrap();
    assert_eq!(fixture["mujoco"], "3.17.0");
    let floats =
        |v: &serde_json::Value| -> Vec<f64> { v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect() };
    let mut env = walker(Walker2dFloor::Stock, "walker-train");
    env.reset(Some(0), &ResetOptions::default()).unwrap();
    env.set_joint_state(&floats(&fixture["qpos"]), &floats(&fixture["qvel"])).unwrap();
    let worst = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
    assert!(worst(&env.observation_f64(), &floats(&fixture["obs0"])) < 1e-12);
    let steps = fixture["steps"].as_array().unwrap();
    assert_eq!(steps.len(), 100);
    let (mut obs_err, mut rew_err) = (0.0f64, 0.0f64);
    for (t, s) in steps.iter().enumerate() {
        let action: Vec<f32> = floats(&s["action"]).iter().map(|&a| a as f32).collect();
        let step = env.step(&action).unwrap();
        obs_err = obs_err.max(worst(&env.observation_f64(), &floats(&s["obs"])));
        rew_err = rew_err.max((step.reward - s["reward"].as_f64().unwrap()).abs());
        for (k, key) in ["forward", "ctrl", "survive"].iter().enumerate() {
            assert!((step.info.terms[k] - s[*key].as_f64().unwrap()).abs() < 1e-6, "step {t}: term {key}");
        }
        assert_eq!(step.terminated, s["terminated"].as_bool().unwrap(), "step {t}");
        assert!((env.qpos()[0] - s["x_position"].as_f64().unwrap()).abs() < 1e-6, "step {t}: x");
        // What the policy gets is the same observation in f32.
        let f32_obs: Vec<f32> = env.observation_f64().iter().map(|&v| v as f32).collect();
        assert_eq!(step.obs, f32_obs);
    }
    assert!(obs_err < 1e-6, "observation differs from Gymnasium by {obs_err:e}");
    assert!(rew_err < 1e-6, "reward differs from Gymnasium by {rew_err:e}");
}

#[test]
fn passes_check_env_with_tiles_and_on_the_stock_floor() {
    for floor in [Walker2dFloor::Tiles, Walker2dFloor::Stock] {
        let checks = check_env(&|| Box::new(standard(walker(floor, "walker-train"), None)), &ResetOptions::default());
        for c in &checks {
            assert!(!matches!(c.outcome, Outcome::Fail(_)), "{floor:?}: {}: {:?}", c.name, c.outcome);
        }
    }
}

/// Runs `steps` steps of the fixture's controller from `seed` 3 on a uniform floor of `mu`;
/// returns the torso's x and the friction of every foot contact met.
fn run_on(mu: f64, steps: usize) -> (f64, Vec<f64>) {
    let mut env = walker(Walker2dFloor::Tiles, "walker-train");
    env.reset(Some(3), &uniform(mu)).unwrap();
    let mut frictions = Vec::new();
    for t in 0..steps {
        let step = env.step(&pd_wave(t, env.qpos(), env.qvel())).unwrap();
        for name in ["foot_geom", "foot_left_geom"] {
            frictions.extend(env.contact_frictions(name));
        }
        if step.terminated {
            break;
        }
    }
    (env.qpos()[0], frictions)
}

#[test]
fn friction_changes_the_dynamics_and_the_tile_friction_is_the_contacts() {
    let (x_ice, mu_ice) = run_on(0.05, 120);
    let (x_grip, mu_grip) = run_on(1.0, 120);
    // priority = 1: the contact takes the tile's friction, not the feet's 1.9.
    assert!(!mu_ice.is_empty() && mu_ice.iter().all(|&m| m == 0.05), "{mu_ice:?}");
    assert!(!mu_grip.is_empty() && mu_grip.iter().all(|&m| m == 1.0), "{mu_grip:?}");
    // The same closed-loop controller travels measurably differently.
    assert!((x_ice - x_grip).abs() > 0.05, "x on 0.05: {x_ice}, on 1.0: {x_grip}");
}

#[test]
fn a_foot_on_a_low_friction_tile_slips_where_on_high_friction_it_holds() {
    // The walker holds its joints (PD); its right foot is pressed down (150 N) onto the floor,
    // then, from step 15, also pulled forward (60 N). Friction bounds what holds it: about
    // mu x 250 N of normal force.
    let slide = |mu: f64| {
        let mut env = walker(Walker2dFloor::Tiles, "walker-train");
        env.reset(Some(1), &uniform(mu)).unwrap();
        let mut start = None;
        for t in 0..35 {
            let a: Vec<f32> = (0..6).map(|j| (-2.0 * env.qpos()[3 + j] - 0.1 * env.qvel()[3 + j]) as f32).collect();
            env.push("foot", if t >= 15 { 60.0 } else { 0.0 }, -150.0);
            env.step(&a).unwrap();
            if t == 15 {
                assert!(!env.contact_frictions("foot_geom").is_empty(), "mu {mu}: the foot is down");
                start = Some(env.geom_position("foot_geom").unwrap()[0]);
            }
        }
        env.geom_position("foot_geom").unwrap()[0] - start.unwrap()
    };
    let (slip, hold) = (slide(0.1), slide(1.0));
    assert!(slip > 0.03, "on 0.1 the foot slid only {slip} m");
    assert!(hold.abs() < 0.005, "on 1.0 the foot moved {hold} m");
}

#[test]
fn the_mode_is_the_tile_under_the_torso_and_contexts_alternate() {
    let mut env = walker(Walker2dFloor::Tiles, "walker-eval:0.1,1.0");
    let (_, info) = env.reset(Some(4), &ResetOptions::default()).unwrap();
    let frictions = env.tile_frictions();
    assert!(frictions.iter().all(|&m| m == 0.1 || m == 1.0));
    // Stretches of 2..6 m of 0.5 m tiles: runs of 4..12 tiles (the floor's ends may cut one).
    let mut runs = vec![1usize];
    for w in frictions.windows(2) {
        if w[0] == w[1] {
            *runs.last_mut().unwrap() += 1;
        } else {
            runs.push(1);
        }
    }
    assert!(runs.len() > 10, "{runs:?}");
    assert!(runs[1..runs.len() - 1].iter().all(|r| (4..=12).contains(r)), "{runs:?}");
    assert_eq!(info.mode, Some(env.friction_at(env.qpos()[0])));
    // The training set: all 1.0, all 0.1, alternating.
    let mut train = walker(Walker2dFloor::Tiles, "walker-train");
    for (k, want) in [(0, vec![1.0]), (1, vec![0.1]), (2, vec![0.1, 1.0])] {
        let ctx = train.contexts().draw(Some(k), &mut rand::SeedableRng::seed_from_u64(k as u64));
        let (_, info) = train.reset(None, &ResetOptions { context: Some(ctx) }).unwrap();
        assert_eq!(info.context_id, Some(k));
        let mut seen = train.tile_frictions();
        seen.sort_by(f64::total_cmp);
        seen.dedup();
        assert_eq!(seen, want, "context {k}");
    }
}

#[test]
fn same_seed_same_episode_and_reward_is_the_sum_of_its_terms() {
    let roll = |seed: u64| {
        let mut env = standard(walker(Walker2dFloor::Tiles, "walker-train"), None);
        let (obs, _) = env.reset(Some(seed), &ResetOptions::default()).unwrap();
        let mut trace = vec![obs];
        for t in 0..200 {
            let a: Vec<f32> = (0..6).map(|j| 0.5 * ((t * (j + 1)) as f32 * 0.37).sin()).collect();
            let s = env.step(&a).unwrap();
            let sum: f64 = s.info.terms.iter().sum();
            assert!((s.reward - sum).abs() < 1e-12, "reward {} vs terms {:?}", s.reward, s.info.terms);
            trace.push(s.obs.clone());
            if s.done() {
                let metrics = s.info.episode.clone().unwrap().metrics;
                assert!(metrics.iter().any(|(n, _)| n == "distance"));
                assert!(metrics.iter().any(|(n, _)| n == "forward_velocity"));
                break;
            }
        }
        trace
    };
    assert_eq!(roll(7), roll(7));
    assert_ne!(roll(7), roll(8));
}

#[test]
fn save_and_load_resume_the_same_trajectory() {
    let mut env = walker(Walker2dFloor::Tiles, "walker-eval:0.05,0.5");
    env.reset(Some(2), &ResetOptions::default()).unwrap();
    for t in 0..30 {
        env.step(&pd_wave(t, env.qpos(), env.qvel())).unwrap();
    }
    let saved = serde_json::to_string(&env.save_state()).unwrap();
    let go = |env: &mut Walker2d| -> Vec<Vec<f32>> {
        (30..60).map(|t| env.step(&pd_wave(t, env.qpos(), env.qvel())).unwrap().obs).collect()
    };
    let first = go(&mut env);
    let mut other = walker(Walker2dFloor::Tiles, "walker-train");
    other.load_state(&serde_json::from_str(&saved).unwrap()).unwrap();
    assert_eq!(other.tile_frictions(), env.tile_frictions());
    assert_eq!(go(&mut other), first);
}

#[test]
fn bad_inputs_are_clear_errors() {
    let err = Walker2d::new(&Walker2dOptions { contexts: "walker-eval:ice".into(), ..Default::default() })
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("walker-eval:0.1,1.0"), "{err}");
    let mut env = walker(Walker2dFloor::Tiles, "walker-train");
    assert!(env.step(&[0.0; 6]).is_err());
    env.reset(Some(0), &ResetOptions::default()).unwrap();
    assert!(env.step(&[0.0; 5]).unwrap_err().to_string().contains("6"));
    assert!(env.reset(None, &uniform(-1.0)).is_err());
}
