//! Box spaces: the bounded vector spaces that observations, actions, goals and initial states
//! live in.

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::error::MocError;

/// A box `[low, high]` in `R^n`, with per-dimension bounds.
///
/// Infinite bounds are allowed (observation spaces often have them); goal, initial-state and
/// action spaces must be bounded to be sampled or rescaled.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BoxSpace {
    /// Lower bound of each dimension.
    #[serde(with = "bounds")]
    pub low: Vec<f32>,
    /// Upper bound of each dimension.
    #[serde(with = "bounds")]
    pub high: Vec<f32>,
}

/// Bounds in JSON: finite values as numbers, infinite ones as the strings `"inf"` / `"-inf"`
/// (JSON has no infinity: serde_json would write `null`, which does not read back, and a spec
/// with an unbounded observation box could not cross the native ABI or a file).
mod bounds {
    use serde::de::Error;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    #[derive(Serialize, Deserialize)]
    #[serde(untagged)]
    enum Bound {
        Finite(f32),
        Named(String),
    }

    pub fn serialize<S: Serializer>(v: &[f32], s: S) -> Result<S::Ok, S::Error> {
        let out: Vec<Bound> = v
            .iter()
            .map(|x| match *x {
                f32::INFINITY => Bound::Named("inf".into()),
                f32::NEG_INFINITY => Bound::Named("-inf".into()),
                x => Bound::Finite(x),
            })
            .collect();
        out.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f32>, D::Error> {
        Vec::<Bound>::deserialize(d)?
            .into_iter()
            .map(|b| match b {
                Bound::Finite(x) => Ok(x),
                Bound::Named(s) => match s.as_str() {
                    "inf" | "+inf" => Ok(f32::INFINITY),
                    "-inf" => Ok(f32::NEG_INFINITY),
                    other => Err(D::Error::custom(format!(
                        "bound `{other}`: expected a number, \"inf\" or \"-inf\""
                    ))),
                },
            })
            .collect()
    }
}

impl BoxSpace {
    /// A box with the given bounds; an error when lengths differ, a bound is NaN or `low > high`.
    pub fn new(low: Vec<f32>, high: Vec<f32>) -> Result<Self, MocError> {
        if low.len() != high.len() {
            return Err(MocError::invalid(format!(
                "box bounds have different lengths: low {} vs high {}",
                low.len(),
                high.len()
            )));
        }
        for (i, (l, h)) in low.iter().zip(&high).enumerate() {
            if l.is_nan() || h.is_nan() || l > h {
                return Err(MocError::invalid(format!(
                    "box bound {i} is invalid: low {l}, high {h}"
                )));
            }
        }
        Ok(Self { low, high })
    }

    /// The box `[low, high]^n` with the same bounds in every dimension.
    pub fn uniform(n: usize, low: f32, high: f32) -> Self {
        Self::new(vec![low; n], vec![high; n]).expect("uniform box with low <= high")
    }

    /// The unbounded box `(-inf, inf)^n`.
    pub fn unbounded(n: usize) -> Self {
        Self::uniform(n, f32::NEG_INFINITY, f32::INFINITY)
    }

    /// Number of dimensions.
    pub fn dim(&self) -> usize {
        self.low.len()
    }

    /// Whether every bound is finite (the box can be sampled and rescaled).
    pub fn is_bounded(&self) -> bool {
        self.low.iter().chain(&self.high).all(|b| b.is_finite())
    }

    /// Whether `x` has the right length and lies inside the box (bounds included).
    pub fn contains(&self, x: &[f32]) -> bool {
        x.len() == self.dim()
            && x.iter()
                .zip(self.low.iter().zip(&self.high))
                .all(|(v, (l, h))| *v >= *l && *v <= *h)
    }

    /// Checks `x` against the box; the error names `field`, the offending index and the bounds.
    pub fn check(&self, field: &str, x: &[f32]) -> Result<(), MocError> {
        if x.len() != self.dim() {
            return Err(MocError::invalid(format!(
                "{field}: expected {} values, got {}",
                self.dim(),
                x.len()
            )));
        }
        for (i, v) in x.iter().enumerate() {
            let (l, h) = (self.low[i], self.high[i]);
            if !(v.is_finite() && *v >= l && *v <= h) {
                return Err(MocError::invalid(format!(
                    "{field}[{i}] = {v} is outside the bounds [{l}, {h}]"
                )));
            }
        }
        Ok(())
    }

    /// A uniform sample from a bounded box.
    pub fn sample(&self, rng: &mut impl Rng) -> Vec<f32> {
        self.low
            .iter()
            .zip(&self.high)
            .map(|(l, h)| {
                if l == h {
                    *l
                } else {
                    rng.random_range(*l..=*h)
                }
            })
            .collect()
    }

    /// Clamps `x` into the box, dimension by dimension.
    pub fn clip(&self, x: &[f32]) -> Vec<f32> {
        x.iter()
            .zip(self.low.iter().zip(&self.high))
            .map(|(v, (l, h))| v.clamp(*l, *h))
            .collect()
    }

    /// Maps `u` in `[-1, 1]^n` affinely onto the box: `low + (u + 1) / 2 * (high - low)`.
    pub fn from_unit(&self, u: &[f32]) -> Vec<f32> {
        u.iter()
            .zip(self.low.iter().zip(&self.high))
            .map(|(u, (l, h))| l + (u + 1.0) * 0.5 * (h - l))
            .collect()
    }

    /// Maps a point of the box to `[-1, 1]^n` (the inverse of [`BoxSpace::from_unit`]).
    pub fn to_unit(&self, x: &[f32]) -> Vec<f32> {
        x.iter()
            .zip(self.low.iter().zip(&self.high))
            .map(|(x, (l, h))| {
                if h > l {
                    2.0 * (x - l) / (h - l) - 1.0
                } else {
                    0.0
                }
            })
            .collect()
    }

    /// Per-dimension centre `(low + high) / 2` and half-width `(high - low) / 2`.
    pub fn centre_and_half_width(&self) -> (Vec<f32>, Vec<f32>) {
        self.low
            .iter()
            .zip(&self.high)
            .map(|(l, h)| ((l + h) * 0.5, (h - l) * 0.5))
            .unzip()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn unbounded_boxes_round_trip_through_json() {
        let b = BoxSpace::new(vec![f32::NEG_INFINITY, -1.5], vec![f32::INFINITY, 2.0]).unwrap();
        let text = serde_json::to_string(&b).unwrap();
        assert_eq!(text, r#"{"low":["-inf",-1.5],"high":["inf",2.0]}"#);
        assert_eq!(serde_json::from_str::<BoxSpace>(&text).unwrap(), b);
        assert!(serde_json::from_str::<BoxSpace>(r#"{"low":["big"],"high":[1]}"#).is_err());
        assert!(serde_json::from_str::<BoxSpace>(r#"{"low":[null],"high":[1]}"#).is_err());
    }

    #[test]
    fn rejects_inverted_bounds() {
        assert!(BoxSpace::new(vec![1.0], vec![0.0]).is_err());
        assert!(BoxSpace::new(vec![0.0, 0.0], vec![1.0]).is_err());
    }

    #[test]
    fn check_names_field_and_bounds() {
        let b = BoxSpace::uniform(2, -1.0, 1.0);
        let err = b.check("task.goal", &[0.0, 2.0]).unwrap_err().to_string();
        assert!(
            err.contains("task.goal[1]") && err.contains("[-1, 1]"),
            "{err}"
        );
        assert!(b.check("g", &[0.0]).is_err());
        assert!(b.check("g", &[f32::NAN, 0.0]).is_err());
        assert!(b.check("g", &[1.0, -1.0]).is_ok());
    }

    #[test]
    fn unit_maps_invert_and_sample_stays_inside() {
        let b = BoxSpace::new(vec![-2.0, 0.0], vec![2.0, 10.0]).unwrap();
        let x = b.from_unit(&[0.5, -1.0]);
        assert_eq!(x, vec![1.0, 0.0]);
        assert_eq!(b.to_unit(&x), vec![0.5, -1.0]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..100 {
            assert!(b.contains(&b.sample(&mut rng)));
        }
    }
}
