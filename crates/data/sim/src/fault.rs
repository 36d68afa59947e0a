//! Injectable faults: what goes wrong, from which step, and how badly.
//!
//! The first four modes are the paper's Push-T faults (the block recoloured, the table's friction
//! halved or removed); the rest go beyond it and hit the other channels a monitor sees: the
//! camera, the actuator, and the proprioceptive state. A fault changes what the world does or
//! what is reported, never what the expert is told: the expert sees the same (possibly
//! corrupted) observation a policy would, and is not told that anything is wrong.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// What goes wrong. Names (serde, [`FromStr`], [`fmt::Display`]) are kebab-case, e.g.
/// `friction-zero`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
#[non_exhaustive]
pub enum FaultMode {
    /// The T is rendered orange from onset (paper). `strength` in `[0, 1]` blends from the nominal
    /// colour (0) to orange (1).
    RecolorOrange,
    /// The T is rendered green from onset (paper). `strength` as for `recolor-orange`.
    RecolorGreen,
    /// The T's damping (the table's friction) goes to half from onset (paper). `strength` in
    /// `[0, 1]` is how far towards half: the damping is scaled by `1 - 0.5 * strength`.
    FrictionHalf,
    /// The T's damping goes to zero from onset, so it slides until a wall stops it (paper).
    /// The damping is scaled by `1 - strength`.
    FrictionZero,
    /// Every frame from onset is black. `strength` is unused.
    CameraBlackout,
    /// The last frame before onset (the reset frame for onset 0) repeats. `strength` is unused.
    CameraFreeze,
    /// Gaussian noise with a standard deviation of `strength` units is added to each axis of each
    /// commanded target before the actuator sees it.
    ActionNoise,
    /// The actuator executes the target commanded `round(strength)` control steps earlier (the
    /// agent holds its start position until the first delayed command arrives).
    ActuatorLag,
    /// The reported agent state drifts by `strength` units per step after onset, along a fixed
    /// direction drawn from the seed; the physics is unaffected.
    ProprioDrift,
}

impl FaultMode {
    /// Every mode, in declaration order.
    pub const ALL: [FaultMode; 9] = [
        FaultMode::RecolorOrange,
        FaultMode::RecolorGreen,
        FaultMode::FrictionHalf,
        FaultMode::FrictionZero,
        FaultMode::CameraBlackout,
        FaultMode::CameraFreeze,
        FaultMode::ActionNoise,
        FaultMode::ActuatorLag,
        FaultMode::ProprioDrift,
    ];

    /// The kebab-case name, e.g. `"friction-zero"`.
    pub const fn name(self) -> &'static str {
        match self {
            FaultMode::RecolorOrange => "recolor-orange",
            FaultMode::RecolorGreen => "recolor-green",
            FaultMode::FrictionHalf => "friction-half",
            FaultMode::FrictionZero => "friction-zero",
            FaultMode::CameraBlackout => "camera-blackout",
            FaultMode::CameraFreeze => "camera-freeze",
            FaultMode::ActionNoise => "action-noise",
            FaultMode::ActuatorLag => "actuator-lag",
            FaultMode::ProprioDrift => "proprio-drift",
        }
    }

    /// The strength used when none is given: the full effect for the paper's modes, 10 units of
    /// action noise, 3 steps of lag, 1 unit per step of drift.
    pub const fn default_strength(self) -> f32 {
        match self {
            FaultMode::ActionNoise => 10.0,
            FaultMode::ActuatorLag => 3.0,
            _ => 1.0,
        }
    }

    /// Whether the mode is one of the paper's four Push-T faults.
    pub const fn in_paper(self) -> bool {
        matches!(
            self,
            FaultMode::RecolorOrange | FaultMode::RecolorGreen | FaultMode::FrictionHalf | FaultMode::FrictionZero
        )
    }

    /// The largest accepted strength: 1 where strength is a fraction of the full effect.
    const fn max_strength(self) -> f32 {
        match self {
            FaultMode::RecolorOrange | FaultMode::RecolorGreen | FaultMode::FrictionHalf | FaultMode::FrictionZero => {
                1.0
            }
            _ => f32::MAX,
        }
    }
}

impl fmt::Display for FaultMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A fault mode name that is not one of [`FaultMode::ALL`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "unknown fault mode `{name}` (expected one of: recolor-orange, recolor-green, friction-half, friction-zero, camera-blackout, camera-freeze, action-noise, actuator-lag, proprio-drift)"
)]
pub struct ParseFaultModeError {
    /// The name that was given.
    pub name: String,
}

impl FromStr for FaultMode {
    type Err = ParseFaultModeError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        FaultMode::ALL.into_iter().find(|m| m.name() == s).ok_or_else(|| ParseFaultModeError { name: s.to_owned() })
    }
}

/// One fault in one episode: `mode` from step `onset_step` on (0 = from the start), at `strength`.
///
/// In serde form `onset_step` defaults to 0 and `strength` to [`FaultMode::default_strength`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(from = "FaultSpecRepr")]
pub struct FaultSpec {
    /// What goes wrong.
    pub mode: FaultMode,
    /// The first step (0-based index of [`crate::Episode::step`] calls) the fault acts on.
    pub onset_step: u32,
    /// How badly; its meaning depends on `mode` (see [`FaultMode`]).
    pub strength: f32,
}

/// The serde form of [`FaultSpec`], where `onset_step` and `strength` may be left out.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FaultSpecRepr {
    mode: FaultMode,
    #[serde(default)]
    onset_step: u32,
    #[serde(default)]
    strength: Option<f32>,
}

impl From<FaultSpecRepr> for FaultSpec {
    fn from(r: FaultSpecRepr) -> Self {
        FaultSpec { mode: r.mode, onset_step: r.onset_step, strength: r.strength.unwrap_or(r.mode.default_strength()) }
    }
}

/// A [`FaultSpec`] whose strength cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum FaultSpecError {
    /// The strength is negative, NaN or infinite.
    #[error("fault `{mode}`: strength {strength} must be finite and non-negative")]
    InvalidStrength {
        /// The fault's mode.
        mode: FaultMode,
        /// The strength given.
        strength: f32,
    },
    /// The strength is a fraction of the full effect and is above 1.
    #[error("fault `{mode}`: strength {strength} is above the full effect, {max}")]
    StrengthAboveFull {
        /// The fault's mode.
        mode: FaultMode,
        /// The strength given.
        strength: f32,
        /// The largest accepted strength.
        max: f32,
    },
}

/// A fault written as `MODE[@ONSET][:STRENGTH]` that does not parse.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ParseFaultSpecError {
    /// The mode name is unknown.
    #[error(transparent)]
    Mode(#[from] ParseFaultModeError),
    /// The onset after `@` is not a step number.
    #[error("fault onset `{onset}` is not a step number")]
    Onset {
        /// The text after `@`.
        onset: String,
    },
    /// The strength after `:` is not a number.
    #[error("fault strength `{strength}` is not a number")]
    Strength {
        /// The text after `:`.
        strength: String,
    },
    /// The strength is a number that cannot be used.
    #[error(transparent)]
    Invalid(#[from] FaultSpecError),
}

impl FaultSpec {
    /// `mode` from `onset_step`, at the mode's [default strength](FaultMode::default_strength).
    pub fn new(mode: FaultMode, onset_step: u32) -> Self {
        Self { mode, onset_step, strength: mode.default_strength() }
    }

    /// The same fault at `strength`.
    pub fn with_strength(self, strength: f32) -> Self {
        Self { strength, ..self }
    }

    /// Whether the fault acts on step `step` (0-based).
    pub fn is_active(&self, step: u32) -> bool {
        step >= self.onset_step
    }

    /// Check that the strength is usable for the mode.
    pub fn validate(&self) -> Result<(), FaultSpecError> {
        let (mode, strength) = (self.mode, self.strength);
        if !strength.is_finite() || strength < 0.0 {
            return Err(FaultSpecError::InvalidStrength { mode, strength });
        }
        let max = mode.max_strength();
        if strength > max {
            return Err(FaultSpecError::StrengthAboveFull { mode, strength, max });
        }
        Ok(())
    }

    /// The factor on the T's nominal damping while the fault is active (1 for non-friction modes).
    pub(crate) fn damping_scale(&self) -> f32 {
        match self.mode {
            FaultMode::FrictionHalf => 1.0 - 0.5 * self.strength,
            FaultMode::FrictionZero => 1.0 - self.strength,
            _ => 1.0,
        }
    }
}

impl FromStr for FaultSpec {
    type Err = ParseFaultSpecError;

    /// Parse `MODE[@ONSET][:STRENGTH]`, e.g. `friction-zero`, `action-noise@50:20`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (rest, strength) = match s.split_once(':') {
            Some((rest, st)) => {
                let v = st.parse::<f32>().map_err(|_| ParseFaultSpecError::Strength { strength: st.to_owned() })?;
                (rest, Some(v))
            }
            None => (s, None),
        };
        let (mode, onset) = match rest.split_once('@') {
            Some((m, o)) => (m, o.parse::<u32>().map_err(|_| ParseFaultSpecError::Onset { onset: o.to_owned() })?),
            None => (rest, 0),
        };
        let mut spec = FaultSpec::new(mode.parse()?, onset);
        if let Some(v) = strength {
            spec.strength = v;
        }
        spec.validate()?;
        Ok(spec)
    }
}

impl fmt::Display for FaultSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}@{}:{}", self.mode, self.onset_step, self.strength)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_mode_round_trips_through_its_name() {
        for m in FaultMode::ALL {
            assert_eq!(m.name().parse::<FaultMode>().unwrap(), m);
            assert_eq!(m.to_string(), m.name());
        }
        assert!("friction_zero".parse::<FaultMode>().is_err());
        assert_eq!(FaultMode::ALL.iter().filter(|m| m.in_paper()).count(), 4);
    }

    #[test]
    fn spec_strings_parse_with_defaults() {
        assert_eq!("friction-zero".parse::<FaultSpec>().unwrap(), FaultSpec::new(FaultMode::FrictionZero, 0));
        let s: FaultSpec = "action-noise@50:20".parse().unwrap();
        assert_eq!(s, FaultSpec { mode: FaultMode::ActionNoise, onset_step: 50, strength: 20.0 });
        assert_eq!(s.to_string().parse::<FaultSpec>().unwrap(), s);
        assert!(matches!("friction-half:2".parse::<FaultSpec>(), Err(ParseFaultSpecError::Invalid(_))));
        assert!(matches!("camera-freeze@x".parse::<FaultSpec>(), Err(ParseFaultSpecError::Onset { .. })));
        assert!(matches!("nope".parse::<FaultSpec>(), Err(ParseFaultSpecError::Mode(_))));
    }

    #[test]
    fn damping_scale_goes_towards_the_target() {
        assert_eq!(FaultSpec::new(FaultMode::FrictionHalf, 0).damping_scale(), 0.5);
        assert_eq!(FaultSpec::new(FaultMode::FrictionZero, 0).damping_scale(), 0.0);
        assert_eq!(FaultSpec::new(FaultMode::FrictionZero, 0).with_strength(0.5).damping_scale(), 0.5);
        assert_eq!(FaultSpec::new(FaultMode::CameraFreeze, 0).damping_scale(), 1.0);
    }
}
