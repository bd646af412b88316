//! The vehicle of design §6.1 [ours]: a dynamic single-track (bicycle) model whose tyre forces
//! saturate at the local friction. Lateral force per axle from a simplified Pacejka curve
//! `F_y = mu F_z D sin(C atan(B alpha))`, longitudinal force limited so that the combined force
//! stays inside the friction circle `mu F_z` (an ideal ABS / traction control), load transfer
//! from the longitudinal acceleration, and a blend into the kinematic bicycle below about
//! 2 m/s, where slip angles are ill-defined. Integrated with RK2 (midpoint) sub-steps; friction
//! is looked up at the start of every sub-step from the position of the car.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VehicleParams {
    pub mass_kg: f64,
    /// Centre of gravity to front / rear axle.
    pub lf_m: f64,
    pub lr_m: f64,
    pub yaw_inertia_kgm2: f64,
    pub cg_height_m: f64,
    /// Simplified Pacejka coefficients, front and rear axle. The rear is stiffer (B) and the
    /// front peaks a little lower (D), so the car understeers, in the linear range and at the
    /// limit, as road cars are set up: at the same friction a neutral car's yaw diverges as
    /// soon as both axles near saturation.
    pub pacejka_b: [f64; 2],
    pub pacejka_c: f64,
    pub pacejka_d: [f64; 2],
    /// Share of the peak lateral force a tyre keeps past the peak slip angle. The simplified
    /// curve alone falls to `sin(C pi / 2)` (0.16 for C = 1.9) at 90 degrees of slip, which
    /// would let a spinning car slide sideways for ever; real tyres keep most of it.
    pub slide_share: f64,
    /// Commanded acceleration at action +1 (m/s^2).
    pub max_accel: f64,
    /// Commanded deceleration at action -1 (m/s^2); above g, so braking is friction limited.
    pub max_brake: f64,
    /// Steering angle at action ±1 (rad) and its rate limit (rad/s).
    pub max_steer: f64,
    pub max_steer_rate: f64,
    /// Drive force tapers to zero at this speed (m/s).
    pub max_speed: f64,
    /// Below `blend_low` the model is kinematic, above `blend_high` dynamic.
    pub blend_low: f64,
    pub blend_high: f64,
}

impl Default for VehicleParams {
    fn default() -> Self {
        Self {
            mass_kg: 1100.0,
            lf_m: 1.16,
            lr_m: 1.42,
            yaw_inertia_kgm2: 1800.0,
            cg_height_m: 0.58,
            pacejka_b: [10.0, 12.0],
            pacejka_c: 1.9,
            pacejka_d: [0.95, 1.0],
            slide_share: 0.8,
            max_accel: 5.0,
            max_brake: 12.0,
            max_steer: std::f64::consts::FRAC_PI_4,
            max_steer_rate: 2.0,
            max_speed: 25.0,
            blend_low: 1.0,
            blend_high: 3.0,
        }
    }
}

pub const G: f64 = 9.81;

/// Position, heading, body-frame velocities, yaw rate and the actual steering angle.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct VehicleState {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    /// Longitudinal and lateral velocity in the body frame (m/s).
    pub vx: f64,
    pub vy: f64,
    pub yaw_rate: f64,
    pub steer: f64,
    /// Longitudinal acceleration of the last sub-step (for load transfer).
    pub ax: f64,
}

impl VehicleState {
    pub fn speed(&self) -> f64 {
        (self.vx * self.vx + self.vy * self.vy).sqrt()
    }
}

/// The steering angle's trigonometry, fixed within a sub-step.
struct SteerTrig {
    sin: f64,
    cos: f64,
    tan: f64,
}

#[derive(Clone, Copy)]
struct Deriv {
    x: f64,
    y: f64,
    yaw: f64,
    vx: f64,
    vy: f64,
    yaw_rate: f64,
    ax: f64,
}

impl VehicleParams {
    fn wheelbase(&self) -> f64 {
        self.lf_m + self.lr_m
    }

    /// Slip angle (rad) of each axle's peak lateral force: where `C atan(B alpha)` is pi/2.
    fn peak_slips(&self) -> [f64; 2] {
        let t = (std::f64::consts::FRAC_PI_2 / self.pacejka_c).tan();
        [t / self.pacejka_b[0], t / self.pacejka_b[1]]
    }

    /// Time derivative of the state for commanded acceleration `accel` (m/s^2) at the current
    /// steering angle (`steer`: its tangent, sine and cosine), on friction `mu`.
    fn deriv(&self, s: &VehicleState, accel: f64, mu: f64, steer: &SteerTrig, peak_slip: [f64; 2]) -> Deriv {
        let (m, lf, lr, l) = (self.mass_kg, self.lf_m, self.lr_m, self.wheelbase());
        let delta = s.steer;
        // Drive force tapers with speed; braking never pushes the car backwards.
        let accel = if accel > 0.0 { accel * (1.0 - s.vx / self.max_speed).clamp(0.0, 1.0) } else { accel };
        let accel = if s.vx <= 0.0 && accel < 0.0 { 0.0 } else { accel };
        // Axle loads with longitudinal load transfer.
        let fz_f = (m * G * lr - m * s.ax * self.cg_height_m) / l;
        let fz_r = (m * G * lf + m * s.ax * self.cg_height_m) / l;
        let (fz_f, fz_r) = (fz_f.max(0.0), fz_r.max(0.0));
        // Lateral forces first: the simplified Pacejka curve, at most mu F_z per axle.
        let vx = s.vx.max(0.1);
        // atan2(y, vx) for vx > 0, as atan (cheaper).
        let alpha_f = delta - ((s.vy + lf * s.yaw_rate) / vx).atan();
        let alpha_r = -((s.vy - lr * s.yaw_rate) / vx).atan();
        let lateral = |alpha: f64, fz: f64, axle: usize| {
            let shape = (self.pacejka_c * (self.pacejka_b[axle] * alpha).atan()).sin();
            let shape =
                if alpha.abs() > peak_slip[axle] { shape.abs().max(self.slide_share).copysign(alpha) } else { shape };
            (mu * fz * self.pacejka_d[axle] * shape).clamp(-mu * fz, mu * fz)
        };
        let fy_f = lateral(alpha_f, fz_f, 0);
        let fy_r = lateral(alpha_r, fz_r, 1);
        // Longitudinal force: rear drive; braking split by load; each axle limited to what the
        // friction circle mu F_z leaves beside its lateral force (design §6.1).
        let fx = m * accel;
        let (fx_f, fx_r) = if fx >= 0.0 { (0.0, fx) } else { (fx * fz_f / (fz_f + fz_r), fx * fz_r / (fz_f + fz_r)) };
        let room = |fz: f64, fy: f64| ((mu * fz).powi(2) - fy * fy).max(0.0).sqrt();
        let (room_f, room_r) = (room(fz_f, fy_f), room(fz_r, fy_r));
        let fx_f = fx_f.clamp(-room_f, room_f);
        let fx_r = fx_r.clamp(-room_r, room_r);
        let (sd, cd, tan_d) = (steer.sin, steer.cos, steer.tan);
        let dyn_vx = (fx_r + fx_f * cd - fy_f * sd) / m + s.vy * s.yaw_rate;
        let dyn_vy = (fy_r + fx_f * sd + fy_f * cd) / m - s.vx * s.yaw_rate;
        let dyn_r = (lf * (fy_f * cd + fx_f * sd) - lr * fy_r) / self.yaw_inertia_kgm2;

        // Kinematic model (no slip): the same longitudinal force, the geometric yaw rate.
        let kin_vx = (fx_f + fx_r) / m;
        // tan(beta) of the kinematic slip angle beta = atan(lr tan(delta) / l).
        let tan_beta = lr * tan_d / l;
        let kin_r_target = s.vx * tan_d / l;
        let kin_vy_target = s.vx * tan_beta;
        // Relax lateral velocity and yaw rate towards the kinematic values quickly.
        let tau = 0.05;
        let kin_vy = (kin_vy_target - s.vy) / tau;
        let kin_r = (kin_r_target - s.yaw_rate) / tau;

        let w = ((s.speed() - self.blend_low) / (self.blend_high - self.blend_low)).clamp(0.0, 1.0);
        let mix = |d: f64, k: f64| w * d + (1.0 - w) * k;
        let (cy, sy) = (s.yaw.cos(), s.yaw.sin());
        let d_vx = mix(dyn_vx, kin_vx);
        // What an accelerometer reads along the body (the force over the mass, without the
        // vy * yaw_rate of the rotating frame) drives the load transfer.
        let accel_x = mix((fx_r + fx_f * cd - fy_f * sd) / m, kin_vx);
        Deriv {
            x: s.vx * cy - s.vy * sy,
            y: s.vx * sy + s.vy * cy,
            yaw: s.yaw_rate,
            vx: d_vx,
            vy: mix(dyn_vy, kin_vy),
            yaw_rate: mix(dyn_r, kin_r),
            ax: accel_x,
        }
    }

    /// Advances `dt` seconds with the action `[accel, steer]` in `[-1, 1]^2`, in `substeps`
    /// RK2 sub-steps; `mu(x, y)` is the friction under the car.
    pub fn step(&self, s: &mut VehicleState, action: [f64; 2], dt: f64, substeps: usize, mu: &dyn Fn(f64, f64) -> f64) {
        let a = action[0].clamp(-1.0, 1.0);
        let accel = if a >= 0.0 { a * self.max_accel } else { a * self.max_brake };
        let steer_target = action[1].clamp(-1.0, 1.0) * self.max_steer;
        let h = dt / substeps as f64;
        let peaks = self.peak_slips();
        for _ in 0..substeps {
            let max_delta = self.max_steer_rate * h;
            s.steer += (steer_target - s.steer).clamp(-max_delta, max_delta);
            let (sin, cos) = s.steer.sin_cos();
            let trig = SteerTrig { sin, cos, tan: sin / cos };
            // The friction under the car at the start of the sub-step holds for all of it.
            let m = mu(s.x, s.y);
            let k1 = self.deriv(s, accel, m, &trig, peaks);
            let mid = advance(s, &k1, 0.5 * h);
            let k2 = self.deriv(&mid, accel, m, &trig, peaks);
            let ax = k2.ax;
            *s = advance(s, &k2, h);
            s.ax = ax;
            if s.vx < 0.0 {
                // Brakes stop the car; they do not reverse it.
                s.vx = 0.0;
            }
            if s.speed() < 1e-9 && accel <= 0.0 {
                s.vy = 0.0;
                s.yaw_rate = 0.0;
            }
        }
    }
}

fn advance(s: &VehicleState, d: &Deriv, h: f64) -> VehicleState {
    VehicleState {
        x: s.x + h * d.x,
        y: s.y + h * d.y,
        yaw: s.yaw + h * d.yaw,
        vx: s.vx + h * d.vx,
        vy: s.vy + h * d.vy,
        yaw_rate: s.yaw_rate + h * d.yaw_rate,
        steer: s.steer,
        ax: d.ax,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.2; // the policy's 5 Hz
    const SUB: usize = 12; // 60 Hz

    fn run(mu: f64, start: VehicleState, action: [f64; 2], seconds: f64) -> Vec<VehicleState> {
        let p = VehicleParams::default();
        let mut s = start;
        let mut out = vec![s];
        for _ in 0..(seconds / DT).round() as usize {
            p.step(&mut s, action, DT, SUB, &|_, _| mu);
            out.push(s);
        }
        out
    }

    fn moving(v: f64) -> VehicleState {
        VehicleState { vx: v, ..VehicleState::default() }
    }

    #[test]
    fn at_rest_with_zero_action_the_car_stays_put() {
        let traj = run(1.0, VehicleState::default(), [0.0, 0.0], 10.0);
        assert!(traj.iter().all(|s| *s == VehicleState::default()));
        // Braking at rest does not move it either.
        let traj = run(1.0, VehicleState::default(), [-1.0, 0.5], 5.0);
        let last = traj.last().unwrap();
        assert!(last.x.abs() < 1e-12 && last.y.abs() < 1e-12 && last.speed() < 1e-12);
    }

    #[test]
    fn full_throttle_is_speed_limited() {
        let traj = run(1.0, VehicleState::default(), [1.0, 0.0], 40.0);
        let v = traj.last().unwrap().vx;
        let vmax = VehicleParams::default().max_speed;
        assert!(v <= vmax && v > 0.95 * vmax, "speed after 40 s: {v}");
        assert!(traj.windows(2).all(|w| w[1].vx >= w[0].vx), "accelerates monotonically");
        assert!(traj.last().unwrap().y.abs() < 1e-9, "straight ahead");
    }

    fn braking_distance(mu: f64) -> f64 {
        let traj = run(mu, moving(15.0), [-1.0, 0.0], 20.0);
        assert!(traj.last().unwrap().vx == 0.0, "stopped");
        traj.last().unwrap().x
    }

    #[test]
    fn braking_distance_scales_with_one_over_mu() {
        let (low, high) = (braking_distance(0.3), braking_distance(1.0));
        // v^2 / (2 mu g): 38.2 m and 11.5 m.
        let ratio = low / high;
        assert!((ratio - 1.0 / 0.3).abs() < 0.5, "ratio {ratio} ({low} m vs {high} m)");
        assert!((high - 15f64.powi(2) / (2.0 * G)).abs() < 2.0, "{high}");
    }

    #[test]
    fn the_same_steering_turns_tighter_on_high_friction() {
        // Constant steering at 10 m/s: on mu 1.0 the car follows a circle; on mu 0.3 the tyres
        // saturate and it runs wide (the point of the task).
        // The radius of the path of the centre of gravity over the last second (a car that
        // spins still has a wide path: its lateral force is at most mu m g).
        let radius = |mu: f64| {
            let traj = run(mu, moving(10.0), [0.0, 0.15], 4.0);
            let n = traj.len();
            let pts: Vec<[f64; 2]> = traj[n - 6..].iter().map(|s| [s.x, s.y]).collect();
            let heading = |a: [f64; 2], b: [f64; 2]| (b[1] - a[1]).atan2(b[0] - a[0]);
            let (h0, h1) = (heading(pts[0], pts[1]), heading(pts[4], pts[5]));
            let dist: f64 =
                pts.windows(2).skip(1).take(3).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])).sum::<f64>()
                    + 0.5
                        * ((pts[1][0] - pts[0][0]).hypot(pts[1][1] - pts[0][1])
                            + (pts[5][0] - pts[4][0]).hypot(pts[5][1] - pts[4][1]));
            let turn = (h1 - h0 + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI;
            dist / turn.abs().max(1e-9)
        };
        let (high, low) = (radius(1.0), radius(0.3));
        // Kinematic radius L / tan(delta) = 21.8 m holds on mu 1.0 (4.6 m/s^2 lateral);
        // on mu 0.3 the path cannot be tighter than v^2 / (mu g) = 34 m.
        assert!((high - 21.8).abs() < 3.0, "path radius on mu 1.0: {high} m");
        assert!(low > 1.3 * high, "path radius {low} m on mu 0.3 vs {high} m on mu 1.0");
    }

    #[test]
    fn same_actions_give_bit_identical_trajectories() {
        let actions = [[1.0, 0.3], [0.2, -0.8], [-0.7, 0.1], [0.5, 0.5]];
        let go = || {
            let p = VehicleParams::default();
            let mut s = moving(8.0);
            let mut out = vec![];
            for a in actions.iter().cycle().take(60) {
                p.step(&mut s, *a, DT, SUB, &|x, _| if x > 30.0 { 0.3 } else { 1.0 });
                out.push(s);
            }
            out
        };
        assert_eq!(go(), go());
    }
}
