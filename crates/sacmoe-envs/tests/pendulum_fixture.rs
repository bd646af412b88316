//! Pendulum-v1 against Gymnasium itself: the same states and actions give the same
//! observations and rewards, bit for bit (fixture recorded by tests/fixtures/record_pendulum.py
//! with gymnasium 1.2.2 and numpy 2.4).

#![allow(clippy::unwrap_used)]

use sacmoe_core::{Env, ResetOptions};
use sacmoe_envs::pendulum::Pendulum;

#[test]
fn matches_gymnasium_recording() {
    let text = include_str!("fixtures/pendulum_v1.json");
    let fixture: serde_json::Value = serde_json::from_str(text).unwrap();
    let mut worst = (0.0f64, 0.0f64);
    for case in fixture["cases"].as_array().unwrap() {
        let mut env = Pendulum::new();
        env.reset(Some(0), &ResetOptions::default()).unwrap();
        env.set_state(case["th"].as_f64().unwrap(), case["thdot"].as_f64().unwrap());
        for (t, a) in case["actions"].as_array().unwrap().iter().enumerate() {
            let step = env.step(&[a.as_f64().unwrap() as f32]).unwrap();
            let want_r = case["rewards"][t].as_f64().unwrap();
            worst.0 = worst.0.max((step.reward - want_r).abs());
            for (i, o) in step.obs.iter().enumerate() {
                let want = case["obs"][t][i].as_f64().unwrap();
                worst.1 = worst.1.max((f64::from(*o) - want).abs());
            }
        }
    }
    // Bit for bit: the float32/float64 mix of Gymnasium's numpy code is reproduced exactly.
    assert_eq!(worst.0, 0.0, "reward differs from Gymnasium by {}", worst.0);
    assert_eq!(worst.1, 0.0, "observation differs from Gymnasium by {}", worst.1);
}
