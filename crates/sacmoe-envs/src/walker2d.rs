//! Walker2d-v5 on MuJoCo with friction tiles (design §6.2).
//!
//! Gymnasium's semantics: the 17-d observation (qpos without the x position, then qvel clipped
//! to +-10), six torques in [-1, 1] (gear 100), four 2 ms RK4 steps per action, reward =
//! forward velocity + 1 while healthy - 1e-3 |a|^2 (the terms `forward`, `ctrl`, `survive` in
//! the info), healthy while 0.8 < z < 2 and the torso angle is within +-`healthy_angle`
//! (the paper's 0.8), reset noise 5e-3 on qpos and qvel, 1500-step episodes (the paper's).
//!
//! The model is Gymnasium's own `walker2d_v5.xml` (read from the installed wheel, path in
//! `SACMOE_WALKER2D_XML`). With [`Walker2dFloor::Tiles`] its floor plane is replaced by box
//! tiles along x with `priority = 1`, so the tile's friction is the contact's (MuJoCo would
//! otherwise take the larger of the two geoms' frictions, and the feet have 1.9). A context
//! assigns every tile the friction at its centre; it is written into the compiled model at
//! reset, without recompiling. The active mode in the info is the friction of the tile under
//! the torso.

use mujoco_rs::prelude::{MjData, MjModel, MjtObjBase, MjtState};
use rand::Rng as _;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use sacmoe_core::config::{Walker2dFloor, Walker2dOptions};
use sacmoe_core::env::{state_from_json, state_to_json, Context};
use sacmoe_core::{BoxSpace, Env, EnvError, Info, ResetOptions, Step};

use crate::contexts::{check_context, mode_at, walker_set, ContextError, ContextSet};

/// The environment variable holding the path of Gymnasium's `walker2d_v5.xml`.
pub const XML_VAR: &str = "SACMOE_WALKER2D_XML";
pub use crate::WALKER_FLOOR_EXTENT as FLOOR_EXTENT;
/// Friction of the stock floor plane (Gymnasium's).
pub const STOCK_FRICTION: f64 = 0.7;
const FRAME_SKIP: usize = 4;
const EPISODE_STEPS: usize = 1500;
const RESET_NOISE: f64 = 5e-3;
const CTRL_COST: f64 = 1e-3;
const HEALTHY_Z: (f64, f64) = (0.8, 2.0);
const VELOCITY_CLIP: f64 = 10.0;
const OBS_DIM: usize = 17;
const ACT_DIM: usize = 6;
/// Tiles are boxes this wide across the walker's plane and this deep, their tops at z = 0.
const TILE_HALF_WIDTH: f64 = 2.0;
const TILE_HALF_DEPTH: f64 = 0.1;
const REWARD_TERMS: &[&str] = &["forward", "ctrl", "survive"];
const STATE_SPEC: MjtState = MjtState::mjSTATE_INTEGRATION;

/// Why the environment could not be built.
#[derive(Debug, thiserror::Error)]
pub enum Walker2dError {
    #[error(
        "{XML_VAR} is not set: it names Gymnasium's walker2d_v5.xml, which the set-up installs; run through ./sacmoe, or `source scripts/env.sh` first"
    )]
    NoModelPath,
    #[error("cannot read the Walker2d model {path} ({err}): run `source scripts/env.sh` to (re)install Gymnasium")]
    Read { path: String, err: std::io::Error },
    #[error(
        "the Walker2d model {path} has no geom named \"floor\" to replace by tiles: is it Gymnasium's walker2d_v5.xml?"
    )]
    NoFloor { path: String },
    #[error("MuJoCo could not load the Walker2d model: {0}")]
    Load(String),
    #[error("env.walker2d.contexts: {0}")]
    Contexts(#[from] ContextError),
}

/// Gymnasium's model with its floor plane replaced by `n` box tiles of `length` from
/// [`FLOOR_EXTENT`]`.0` (named `tile_0` ...; friction set per context at reset).
pub fn tiled_xml(stock: &str, length: f64, path: &str) -> Result<String, Walker2dError> {
    let no_floor = || Walker2dError::NoFloor { path: path.into() };
    let at = stock.find("name=\"floor\"").ok_or_else(no_floor)?;
    let start = stock[..at].rfind("<geom").ok_or_else(no_floor)?;
    let end = at + stock[at..].find("/>").ok_or_else(no_floor)? + 2;
    let mut tiles = String::new();
    for i in 0..tile_count(length) {
        let centre = tile_centre(i, length);
        let shade = if i % 2 == 0 { "0.8 0.9 0.8 1" } else { "0.7 0.8 0.7 1" };
        tiles.push_str(&format!(
            "<geom name=\"tile_{i}\" type=\"box\" pos=\"{centre} 0 {}\" size=\"{} {TILE_HALF_WIDTH} {TILE_HALF_DEPTH}\" \
             conaffinity=\"1\" condim=\"3\" priority=\"1\" friction=\"1 .1 .1\" rgba=\"{shade}\"/>\n",
            -TILE_HALF_DEPTH,
            length / 2.0
        ));
    }
    Ok(format!("{}{}{}", &stock[..start], tiles, &stock[end..]))
}

/// The x of tile `i`'s centre (tiles of `length` from [`FLOOR_EXTENT`]`.0`).
fn tile_centre(i: usize, length: f64) -> f64 {
    FLOOR_EXTENT.0 + (i as f64 + 0.5) * length
}

/// The number of tiles of `length` covering [`FLOOR_EXTENT`].
pub fn tile_count(length: f64) -> usize {
    ((FLOOR_EXTENT.1 - FLOOR_EXTENT.0) / length).ceil() as usize
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct Episode {
    context: Context,
    steps: usize,
    x_start: f64,
    done: bool,
}

#[derive(Serialize, Deserialize)]
struct Saved {
    episode: Option<Episode>,
    rng: ChaCha8Rng,
    mujoco: Vec<f64>,
}

pub struct Walker2d {
    data: MjData<Box<MjModel>>,
    floor: Walker2dFloor,
    tile_length: f64,
    /// Geom ids of the tiles, in order along x.
    tiles: Vec<usize>,
    healthy_angle: f64,
    dt: f64,
    contexts: ContextSet,
    init_qpos: Vec<f64>,
    rng: ChaCha8Rng,
    episode: Option<Episode>,
    obs_space: BoxSpace,
    act_space: BoxSpace,
}

impl Walker2d {
    /// Builds the environment from the model file `SACMOE_WALKER2D_XML` names.
    pub fn new(opts: &Walker2dOptions) -> Result<Self, Walker2dError> {
        let path = std::env::var(XML_VAR).map_err(|_| Walker2dError::NoModelPath)?;
        let stock = std::fs::read_to_string(&path).map_err(|err| Walker2dError::Read { path: path.clone(), err })?;
        Self::from_xml(&stock, &path, opts)
    }

    /// Builds the environment from the text of Gymnasium's model (`path` only names it in errors).
    pub fn from_xml(stock: &str, path: &str, opts: &Walker2dOptions) -> Result<Self, Walker2dError> {
        let contexts = walker_set(&opts.contexts, FLOOR_EXTENT, (opts.stretch[0], opts.stretch[1]))?;
        let xml = match opts.floor {
            Walker2dFloor::Stock => stock.to_string(),
            Walker2dFloor::Tiles => tiled_xml(stock, opts.tile_length, path)?,
        };
        let model = MjModel::from_xml_string(&xml).map_err(|e| Walker2dError::Load(e.to_string()))?;
        let tiles = match opts.floor {
            Walker2dFloor::Stock => Vec::new(),
            Walker2dFloor::Tiles => (0..tile_count(opts.tile_length))
                .map(|i| {
                    model
                        .name_to_id(MjtObjBase::mjOBJ_GEOM, &format!("tile_{i}"))
                        .ok_or_else(|| Walker2dError::Load(format!("tile_{i} missing from the compiled model")))
                })
                .collect::<Result<_, _>>()?,
        };
        let init_qpos = model.qpos0().to_vec();
        let data = MjData::new(Box::new(model));
        let dt = data.model_opt().timestep * FRAME_SKIP as f64;
        Ok(Self {
            data,
            floor: opts.floor,
            tile_length: opts.tile_length,
            tiles,
            healthy_angle: opts.healthy_angle,
            dt,
            contexts,
            init_qpos,
            rng: ChaCha8Rng::seed_from_u64(0),
            episode: None,
            obs_space: BoxSpace::new(vec![f32::NEG_INFINITY; OBS_DIM], vec![f32::INFINITY; OBS_DIM])
                .expect("static bounds"),
            act_space: BoxSpace::new(vec![-1.0; ACT_DIM], vec![1.0; ACT_DIM]).expect("static bounds"),
        })
    }

    pub fn contexts(&self) -> &ContextSet {
        &self.contexts
    }

    /// Seconds per environment step (frame skip x timestep).
    pub fn dt(&self) -> f64 {
        self.dt
    }

    pub fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }

    pub fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }

    /// The observation in full precision (the policy gets it as f32).
    pub fn observation_f64(&self) -> Vec<f64> {
        let qpos = self.data.qpos();
        let qvel = self.data.qvel();
        qpos[1..].iter().copied().chain(qvel.iter().map(|v| v.clamp(-VELOCITY_CLIP, VELOCITY_CLIP))).collect()
    }

    /// Sets the joint state as Gymnasium's `set_state` does after `mj_resetData`: qpos, qvel,
    /// then forward dynamics (for the equivalence test and scripted situations).
    pub fn set_joint_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<(), EnvError> {
        if qpos.len() != self.data.qpos().len() || qvel.len() != self.data.qvel().len() {
            return Err(EnvError::State(format!(
                "qpos needs {} values and qvel {}",
                self.data.qpos().len(),
                self.data.qvel().len()
            )));
        }
        self.data.reset();
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.forward();
        if let Some(ep) = self.episode.as_mut() {
            ep.x_start = qpos[0];
        }
        Ok(())
    }

    /// The sliding friction of the tile at `x` (the stock floor's where there are no tiles).
    pub fn friction_at(&self, x: f64) -> f64 {
        match self.tile_index(x) {
            Some(i) => self.data.model().geom_friction()[self.tiles[i]][0],
            None => STOCK_FRICTION,
        }
    }

    /// World position of the geom `name` (`foot_geom`, `foot_left_geom`, `torso_geom`, ...).
    pub fn geom_position(&self, name: &str) -> Option<[f64; 3]> {
        let id = self.data.model().name_to_id(MjtObjBase::mjOBJ_GEOM, name)?;
        Some(self.data.geom_xpos()[id])
    }

    /// The sliding friction of every contact the geom `name` has now (MuJoCo's contact list).
    pub fn contact_frictions(&self, name: &str) -> Vec<f64> {
        let Some(id) = self.data.model().name_to_id(MjtObjBase::mjOBJ_GEOM, name) else { return Vec::new() };
        let id = id as i32;
        self.data.contact().iter().filter(|c| c.geom.contains(&id)).map(|c| c.friction[0]).collect()
    }

    /// Applies the force (`fx`, `fz`) (N) to the body `name` (`torso`, `foot`, `foot_left`, ...)
    /// until the next reset (for scripted tests).
    pub fn push(&mut self, name: &str, fx: f64, fz: f64) {
        if let Some(id) = self.data.model().name_to_id(MjtObjBase::mjOBJ_BODY, name) {
            self.data.xfrc_applied_mut()[id][0] = fx;
            self.data.xfrc_applied_mut()[id][2] = fz;
        }
    }

    /// Friction of every tile, in order along x (empty on the stock floor).
    pub fn tile_frictions(&self) -> Vec<f64> {
        self.tiles.iter().map(|&g| self.data.model().geom_friction()[g][0]).collect()
    }

    fn tile_index(&self, x: f64) -> Option<usize> {
        if self.tiles.is_empty() {
            return None;
        }
        let i = ((x - FLOOR_EXTENT.0) / self.tile_length).floor().max(0.0) as usize;
        Some(i.min(self.tiles.len() - 1))
    }

    /// Writes the context's friction into every tile (the value at the tile's centre).
    fn apply_context(&mut self, context: &Context) {
        let values: Vec<f64> =
            (0..self.tiles.len()).map(|i| mode_at(&context.segments, tile_centre(i, self.tile_length))).collect();
        // SAFETY: only the friction of existing geoms changes: no size, index or address does.
        let model = unsafe { self.data.model_mut() };
        let friction = model.geom_friction_mut();
        for (&g, mu) in self.tiles.iter().zip(values) {
            friction[g][0] = mu;
        }
    }

    fn healthy(&self) -> bool {
        let q = self.data.qpos();
        let (z, angle) = (q[1], q[2]);
        HEALTHY_Z.0 < z && z < HEALTHY_Z.1 && -self.healthy_angle < angle && angle < self.healthy_angle
    }

    fn info(&self, terms: Vec<f64>) -> Info {
        let context_id = self.episode.as_ref().map(|e| e.context.id);
        Info { terms, mode: Some(self.friction_at(self.data.qpos()[0])), context_id, episode: None }
    }

    fn obs(&self) -> Vec<f32> {
        self.observation_f64().into_iter().map(|v| v as f32).collect()
    }
}

impl Env for Walker2d {
    fn observation_space(&self) -> &BoxSpace {
        &self.obs_space
    }
    fn action_space(&self) -> &BoxSpace {
        &self.act_space
    }
    fn reward_terms(&self) -> &[&'static str] {
        REWARD_TERMS
    }
    fn max_episode_steps(&self) -> Option<usize> {
        Some(EPISODE_STEPS)
    }

    fn reset(&mut self, seed: Option<u64>, options: &ResetOptions) -> Result<(Vec<f32>, Info), EnvError> {
        if let Some(seed) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
        }
        let context = self.contexts.reset_context(options, &mut self.rng)?;
        if self.floor == Walker2dFloor::Tiles {
            self.apply_context(&context);
        }
        let qpos: Vec<f64> =
            self.init_qpos.iter().map(|q| q + self.rng.random_range(-RESET_NOISE..RESET_NOISE)).collect();
        let qvel: Vec<f64> =
            (0..self.data.qvel().len()).map(|_| self.rng.random_range(-RESET_NOISE..RESET_NOISE)).collect();
        self.episode = Some(Episode { context, steps: 0, x_start: qpos[0], done: false });
        self.set_joint_state(&qpos, &qvel)?;
        Ok((self.obs(), self.info(vec![0.0; REWARD_TERMS.len()])))
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        if action.len() != ACT_DIM {
            return Err(EnvError::ActionShape { expected: ACT_DIM, got: action.len() });
        }
        match &self.episode {
            None => return Err(EnvError::StepBeforeReset),
            Some(ep) if ep.done => return Err(EnvError::StepAfterDone),
            Some(_) => {}
        }
        let x_before = self.data.qpos()[0];
        for (c, &a) in self.data.ctrl_mut().iter_mut().zip(action) {
            *c = f64::from(a);
        }
        for _ in 0..FRAME_SKIP {
            self.data.step();
        }
        let x_velocity = (self.data.qpos()[0] - x_before) / self.dt;
        let healthy = self.healthy();
        let ctrl = -CTRL_COST * action.iter().map(|&a| f64::from(a).powi(2)).sum::<f64>();
        let survive = if healthy { 1.0 } else { 0.0 };
        let terms = vec![x_velocity, ctrl, survive];
        // Gymnasium's order of operations: (forward + healthy) - ctrl cost.
        let reward = terms.iter().sum();
        let terminated = !healthy;
        if let Some(ep) = self.episode.as_mut() {
            ep.steps += 1;
            ep.done = terminated;
        }
        Ok(Step { obs: self.obs(), reward, terminated, truncated: false, info: self.info(terms) })
    }

    fn episode_metrics(&self) -> Vec<(String, f64)> {
        let Some(ep) = &self.episode else { return Vec::new() };
        let distance = self.data.qpos()[0] - ep.x_start;
        let seconds = ep.steps as f64 * self.dt;
        let velocity = if seconds > 0.0 { distance / seconds } else { 0.0 };
        vec![("distance".into(), distance), ("forward_velocity".into(), velocity)]
    }

    fn save_state(&self) -> serde_json::Value {
        let mujoco = self.data.state(STATE_SPEC as u32).to_vec();
        state_to_json(&Saved { episode: self.episode.clone(), rng: self.rng.clone(), mujoco })
    }

    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), EnvError> {
        let saved: Saved = state_from_json(state)?;
        if let Some(ep) = &saved.episode {
            check_context(&ep.context)?;
            if self.floor == Walker2dFloor::Tiles {
                self.apply_context(&ep.context);
            }
        }
        self.data.set_state(&saved.mujoco, STATE_SPEC as u32).map_err(|e| EnvError::State(e.to_string()))?;
        self.data.forward();
        self.episode = saved.episode;
        self.rng = saved.rng;
        Ok(())
    }
}
