//! Radio configuration: named link profiles, fault knobs, validation.

use core::fmt;
use core::str::FromStr;

use serde::{Deserialize, Serialize};

use super::RadioError;

/// A named radio link. The profile fixes the largest payload a frame can carry, the frame
/// overhead counted in "bytes on air", and a default range in map cells.
///
/// Serialized (serde, `FromStr`, `Display`) by its kebab-case name: `nrf24`, `ble-adv`,
/// `lora-us915-sf10`, `ieee802154`, `ideal`. See `docs/RADIO.md` for where each number comes from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Profile {
    /// Nordic nRF24L01(+) Enhanced ShockBurst (the Crazyflie radio): 32-byte payload.
    Nrf24,
    /// Bluetooth LE legacy advertising, manufacturer-specific data: 24 usable bytes.
    BleAdv,
    /// LoRaWAN US915 at SF10 / 125 kHz (DR0): 11-byte application payload.
    LoraUs915Sf10,
    /// IEEE 802.15.4 (2.4 GHz O-QPSK), short addresses, PAN-id compression: 116 bytes.
    Ieee802154,
    /// A perfect link: a 65,535-byte payload limit (no physical limit; it bounds the emulator's
    /// buffers), no frame overhead, range covering any map.
    #[default]
    Ideal,
}

impl Profile {
    /// Every profile, in a fixed order (for CLIs, docs and tests).
    pub const ALL: [Profile; 5] = [
        Profile::Nrf24,
        Profile::BleAdv,
        Profile::LoraUs915Sf10,
        Profile::Ieee802154,
        Profile::Ideal,
    ];

    /// The profile's name as used in configs and on the command line.
    pub const fn name(self) -> &'static str {
        match self {
            Profile::Nrf24 => "nrf24",
            Profile::BleAdv => "ble-adv",
            Profile::LoraUs915Sf10 => "lora-us915-sf10",
            Profile::Ieee802154 => "ieee802154",
            Profile::Ideal => "ideal",
        }
    }

    /// Largest payload in bytes one frame carries.
    pub const fn payload_limit(self) -> usize {
        match self {
            Profile::Nrf24 => 32,
            Profile::BleAdv => 24,
            Profile::LoraUs915Sf10 => 11,
            Profile::Ieee802154 => 116,
            Profile::Ideal => 65_535,
        }
    }

    /// Bytes each frame adds to its payload on air (addressing, header, check; preambles and
    /// sync words not counted). Used only for the `bytes_on_air` statistic.
    pub const fn frame_overhead_bytes(self) -> usize {
        match self {
            // address 5 + packet control field (9 bits, counted as 2) + CRC-16.
            Profile::Nrf24 => 9,
            // access address 4 + PDU header 2 + AdvA 6 + flags AD 3 + manufacturer AD header 4
            // + CRC-24 3.
            Profile::BleAdv => 22,
            // MHDR 1 + FHDR 7 + FPort 1 + MIC 4 + PHY payload CRC 2.
            Profile::LoraUs915Sf10 => 15,
            // PHR 1 + MAC header 9 + FCS 2.
            Profile::Ieee802154 => 12,
            Profile::Ideal => 0,
        }
    }

    /// Default radio range in map cells when the config leaves `range` unset.
    pub const fn default_range(self) -> f32 {
        match self {
            Profile::Nrf24 => 16.0,
            Profile::BleAdv => 8.0,
            Profile::LoraUs915Sf10 => 64.0,
            Profile::Ieee802154 => 12.0,
            Profile::Ideal => 1.0e6,
        }
    }
}

impl fmt::Display for Profile {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The name given to [`Profile::from_str`] is not a known profile.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown radio profile `{0}` (known: nrf24, ble-adv, lora-us915-sf10, ieee802154, ideal)")]
pub struct UnknownProfile(pub String);

impl FromStr for Profile {
    type Err = UnknownProfile;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Profile::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| UnknownProfile(s.to_owned()))
    }
}

/// Gilbert-Elliott burst loss: each directed link is a two-state Markov chain (good, bad)
/// advanced once per step; a frame on the link is lost with the current state's loss
/// probability.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GilbertElliott {
    /// Probability per step of moving from good to bad.
    pub p_gb: f64,
    /// Probability per step of moving from bad to good (mean bad sojourn `1 / p_bg` steps).
    pub p_bg: f64,
    /// Loss probability in the good state.
    pub loss_good: f64,
    /// Loss probability in the bad state.
    pub loss_bad: f64,
}

impl Default for GilbertElliott {
    /// The classic Gilbert channel: lossless good state, lossy bad state, bursts of 4 steps on
    /// average, bad about 4.8 % of the time.
    fn default() -> Self {
        GilbertElliott {
            p_gb: 0.0125,
            p_bg: 0.25,
            loss_good: 0.0,
            loss_bad: 1.0,
        }
    }
}

impl GilbertElliott {
    /// Long-run fraction of steps spent in the bad state, `p_gb / (p_gb + p_bg)`
    /// (0 when both transition probabilities are 0: the chain then stays good).
    pub fn stationary_bad(&self) -> f64 {
        let s = self.p_gb + self.p_bg;
        if s > 0.0 {
            self.p_gb / s
        } else {
            0.0
        }
    }

    /// Long-run loss probability of a frame sent every step.
    pub fn stationary_loss(&self) -> f64 {
        let b = self.stationary_bad();
        (1.0 - b) * self.loss_good + b * self.loss_bad
    }

    /// Mean number of consecutive steps in the bad state, `1 / p_bg` (infinite if `p_bg` is 0).
    pub fn mean_bad_steps(&self) -> f64 {
        1.0 / self.p_bg
    }
}

/// Everything the radio emulator needs besides the payload size, the team size and the seed.
///
/// All fault probabilities default to 0, `latency_steps` to 1 (delivery at the next step, the
/// paper's setting), `frame_check` to `true`, `profile` to `ideal`, and `range` to the profile's
/// default. Deserializes from partial TOML/JSON (missing fields take these defaults; unknown
/// fields are an error).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RadioConfig {
    /// The link profile (payload limit, overhead, default range).
    pub profile: Profile,
    /// Disk range `rho` in map cells: `j` hears `i` iff `d(i, j) < rho`. `None` takes
    /// [`Profile::default_range`]; [`crate::radio::Radio::config`] shows the resolved value.
    pub range: Option<f32>,
    /// Independent (Bernoulli) frame loss probability per link and frame.
    pub loss: f64,
    /// Optional bursty loss on top of `loss`.
    pub burst: Option<GilbertElliott>,
    /// Steps from sending to delivery, at least 1: a frame sent at step `t` is in the inbox
    /// for step `t + latency_steps`.
    pub latency_steps: u32,
    /// Probability that a delivered frame arrives twice (the copy right after the original).
    pub duplicate_prob: f64,
    /// Probability that a delivered frame is held back one extra step and placed after the
    /// frames that arrive on time in that step's inbox.
    pub reorder_prob: f64,
    /// Bit error rate applied independently to every payload bit.
    pub ber: f64,
    /// `true`: a frame with any bit error is dropped (counted as a CRC drop). `false`: the
    /// garbled payload is delivered.
    pub frame_check: bool,
}

impl Default for RadioConfig {
    fn default() -> Self {
        RadioConfig {
            profile: Profile::Ideal,
            range: None,
            loss: 0.0,
            burst: None,
            latency_steps: 1,
            duplicate_prob: 0.0,
            reorder_prob: 0.0,
            ber: 0.0,
            frame_check: true,
        }
    }
}

impl RadioConfig {
    /// A fault-free config for `profile` with its default range.
    pub fn for_profile(profile: Profile) -> Self {
        RadioConfig {
            profile,
            ..RadioConfig::default()
        }
    }

    /// The range actually used: `range`, or the profile's default.
    pub fn resolved_range(&self) -> f32 {
        self.range.unwrap_or(self.profile.default_range())
    }

    /// Checks every field and that `payload_bytes` fits the profile.
    pub fn validate(&self, payload_bytes: usize) -> Result<(), RadioError> {
        if payload_bytes == 0 {
            return Err(RadioError::InvalidConfig {
                field: "payload_bytes",
                reason: "must be at least 1",
            });
        }
        let limit = self.profile.payload_limit();
        if payload_bytes > limit {
            return Err(RadioError::PayloadOverProfileLimit {
                profile: self.profile,
                payload_bytes,
                limit,
            });
        }
        let range = self.resolved_range();
        if !(range.is_finite() && range > 0.0) {
            return Err(RadioError::InvalidConfig {
                field: "range",
                reason: "must be finite and > 0",
            });
        }
        if self.latency_steps == 0 {
            return Err(RadioError::InvalidConfig {
                field: "latency_steps",
                reason: "must be at least 1 (a frame is heard at the next step at the earliest)",
            });
        }
        check_prob("loss", self.loss)?;
        check_prob("duplicate_prob", self.duplicate_prob)?;
        check_prob("reorder_prob", self.reorder_prob)?;
        check_prob("ber", self.ber)?;
        if let Some(ge) = &self.burst {
            check_prob("burst.p_gb", ge.p_gb)?;
            check_prob("burst.p_bg", ge.p_bg)?;
            check_prob("burst.loss_good", ge.loss_good)?;
            check_prob("burst.loss_bad", ge.loss_bad)?;
        }
        Ok(())
    }
}

fn check_prob(field: &'static str, p: f64) -> Result<(), RadioError> {
    if (0.0..=1.0).contains(&p) {
        Ok(())
    } else {
        Err(RadioError::InvalidConfig {
            field,
            reason: "must be a probability in [0, 1]",
        })
    }
}
