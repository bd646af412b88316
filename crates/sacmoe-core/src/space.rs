//! Box spaces: a product of closed intervals, validated at construction.

use serde::{Deserialize, Serialize};
use thiserror::Error;

#[derive(Debug, Error, PartialEq)]
pub enum SpaceError {
    #[error("box space has {low} lower bounds but {high} upper bounds")]
    ShapeMismatch { low: usize, high: usize },
    #[error("box space has no dimensions")]
    Empty,
    #[error("box space bound {index} is NaN")]
    NanBound { index: usize },
    #[error("box space bound {index}: low {low} is above high {high}")]
    Inverted { index: usize, low: f32, high: f32 },
}

/// A box `[low_0, high_0] x ... x [low_n, high_n]`, possibly unbounded (±inf) in some dimensions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BoxSpace {
    low: Vec<f32>,
    high: Vec<f32>,
}

impl BoxSpace {
    pub fn new(low: Vec<f32>, high: Vec<f32>) -> Result<Self, SpaceError> {
        if low.len() != high.len() {
            return Err(SpaceError::ShapeMismatch { low: low.len(), high: high.len() });
        }
        if low.is_empty() {
            return Err(SpaceError::Empty);
        }
        for (index, (&lo, &hi)) in low.iter().zip(&high).enumerate() {
            if lo.is_nan() || hi.is_nan() {
                return Err(SpaceError::NanBound { index });
            }
            if lo > hi {
                return Err(SpaceError::Inverted { index, low: lo, high: hi });
            }
        }
        Ok(Self { low, high })
    }

    /// The same interval `[low, high]` in every one of `dim` dimensions.
    pub fn uniform(dim: usize, low: f32, high: f32) -> Result<Self, SpaceError> {
        Self::new(vec![low; dim], vec![high; dim])
    }

    pub fn dim(&self) -> usize {
        self.low.len()
    }

    pub fn low(&self) -> &[f32] {
        &self.low
    }

    pub fn high(&self) -> &[f32] {
        &self.high
    }

    /// True when every dimension has finite bounds (required of action spaces).
    pub fn is_bounded(&self) -> bool {
        self.low.iter().chain(&self.high).all(|v| v.is_finite())
    }

    pub fn contains(&self, x: &[f32]) -> bool {
        x.len() == self.dim()
            && x.iter().zip(self.low.iter().zip(&self.high)).all(|(&v, (&lo, &hi))| v >= lo && v <= hi)
    }

    /// Maps an action in `[-1, 1]^n` (the policy's squashed output) into the box, as
    /// stable-baselines3's `unscale_action` does.
    pub fn unscale(&self, a: &[f32]) -> Vec<f32> {
        a.iter().zip(self.low.iter().zip(&self.high)).map(|(&v, (&lo, &hi))| lo + 0.5 * (v + 1.0) * (hi - lo)).collect()
    }

    /// The inverse of [`BoxSpace::unscale`].
    pub fn scale(&self, a: &[f32]) -> Vec<f32> {
        a.iter().zip(self.low.iter().zip(&self.high)).map(|(&v, (&lo, &hi))| 2.0 * (v - lo) / (hi - lo) - 1.0).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validation_rejects_bad_bounds() {
        assert_eq!(BoxSpace::new(vec![0.0], vec![1.0, 2.0]), Err(SpaceError::ShapeMismatch { low: 1, high: 2 }));
        assert_eq!(BoxSpace::new(vec![], vec![]), Err(SpaceError::Empty));
        assert_eq!(BoxSpace::new(vec![f32::NAN], vec![1.0]), Err(SpaceError::NanBound { index: 0 }));
        assert!(matches!(BoxSpace::new(vec![0.0, 2.0], vec![1.0, 1.0]), Err(SpaceError::Inverted { index: 1, .. })));
    }

    #[test]
    fn scale_round_trips_and_maps_the_unit_box() {
        let s = BoxSpace::new(vec![-2.0, 0.0], vec![2.0, 10.0]).unwrap();
        assert_eq!(s.unscale(&[-1.0, 1.0]), vec![-2.0, 10.0]);
        assert_eq!(s.unscale(&[0.0, 0.0]), vec![0.0, 5.0]);
        let back = s.scale(&s.unscale(&[0.25, -0.5]));
        assert!((back[0] - 0.25).abs() < 1e-6 && (back[1] + 0.5).abs() < 1e-6);
        assert!(s.contains(&[2.0, 10.0]) && !s.contains(&[2.1, 0.0]) && !s.contains(&[0.0]));
    }
}
