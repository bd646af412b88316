//! Times the parts of one SAC update at obs 17, act 6, [256, 256], batch 256, one thread.
//! `cargo run --release -p sacmoe-agent --example profile_update`

use std::time::Instant;

use sacmoe_agent::update::DeviceBatch;
use sacmoe_agent::Sac;
use sacmoe_core::config::SacConfig;
use sacmoe_core::replay::Batch;
use sacmoe_core::seed::stream;
use tch::Tensor;

fn time(name: &str, n: usize, mut f: impl FnMut()) {
    for _ in 0..10 {
        f();
    }
    let t = Instant::now();
    for _ in 0..n {
        f();
    }
    println!("{name:40} {:8.3} ms", t.elapsed().as_secs_f64() * 1e3 / n as f64);
}

fn main() {
    tch::set_num_threads(1);
    elementwise();
    let (o, a, b) = (17usize, 6usize, 256usize);
    let mut sac = Sac::new(o, a, &SacConfig::default(), &mut stream(0, "init"), tch::Device::Cpu);
    let batch = Batch {
        obs: vec![0.1; b * o],
        actions: vec![0.2; b * a],
        rewards: vec![1.0; b],
        next_obs: vec![0.3; b * o],
        terminated: vec![0.0; b],
    };
    let db = DeviceBatch::new(&batch, &sac);
    let mut noise = stream(0, "u");
    let eps = sac.draw_noise(b, &mut noise);
    let alpha = Tensor::from_slice(&[0.5f32]);
    time("full update", 200, || {
        sac.update(&db, &mut noise);
    });
    time("draw noise", 200, || {
        sac.draw_noise(b, &mut noise);
    });
    time("batch upload", 200, || {
        DeviceBatch::new(&batch, &sac);
    });
    time("actor fwd (sample)", 200, || {
        sac.sample_actions(&db.obs, &eps.pi);
    });
    time("td target", 200, || {
        sac.td_target(&db, &eps.next, &alpha);
    });
    time("critic loss fwd", 200, || {
        sac.critic_loss(&db, &alpha);
    });
    time("critic loss fwd+bwd", 200, || {
        let l = sac.critic_loss(&db, &sac.td_target(&db, &eps.next, &alpha));
        Tensor::run_backward(&[&l], sac.critic.params.params(), false, false);
    });
    time("actor loss fwd+bwd", 200, || {
        let (ap, lp) = sac.sample_actions(&db.obs, &eps.pi);
        let l = sac.actor_loss(&db.obs, &ap, &lp, &alpha);
        Tensor::run_backward(&[&l], sac.actor.params.params(), false, false);
    });
    let g = sac.critic.params.flat().randn_like() * 0.01;
    time("adam critic", 200, || sac.critic_opt.step(sac.critic.params.flat(), &g));
    let g = sac.actor.params.flat().randn_like() * 0.01;
    time("adam actor", 200, || sac.actor_opt.step(sac.actor.params.flat(), &g));
    time("polyak", 200, || sac.polyak(0.005));
    let x = Tensor::randn([256, 256], (tch::Kind::Float, tch::Device::Cpu));
    let w = Tensor::randn([256, 256], (tch::Kind::Float, tch::Device::Cpu));
    time("one 256^3 matmul", 500, || {
        let _ = x.matmul(&w);
    });
    time("one relu 256x256", 500, || {
        let _ = x.relu();
    });
}

#[allow(dead_code)]
fn elementwise() {
    let n = 144_000;
    let x = Tensor::randn([n], (tch::Kind::Float, tch::Device::Cpu));
    let y = Tensor::randn([n], (tch::Kind::Float, tch::Device::Cpu));
    time("add_ 144k", 500, || {
        let _ = x.shallow_clone().g_add_(&y);
    });
    time("mul_scalar_ 144k", 500, || {
        let _ = x.shallow_clone().g_mul_scalar_(0.999);
    });
    time("sqrt 144k", 500, || {
        let _ = y.abs().sqrt();
    });
    time("lerp_ 144k", 500, || {
        let _ = x.shallow_clone().lerp_(&y, 0.1);
    });
}
