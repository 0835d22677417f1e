//! The physics of an acoustic packet on the shared medium (issue 35, decision B29): how loud
//! it arrives, how loud the sea is, and the probability that its bits survive.
//!
//! * **Transmission loss** over d metres at carrier f (kHz), after Urick:
//!   TL(d) = k·10·log₁₀(d) + α(f)·d/1000 dB, k the spreading exponent (1 cylindrical, 2
//!   spherical, 1.5 "practical", the default), d at least 1 m;
//! * **Thorp's absorption** (dB/km, f in kHz):
//!   α(f) = 0.11 f²/(1 + f²) + 44 f²/(4100 + f²) + 2.75·10⁻⁴ f² + 0.003;
//! * **Levels**: the received level RL = SL − TL (dB re 1 µPa), SL the source level at 1 m;
//!   the noise over the band NL = N₀ + 10·log₁₀(B), N₀ the ambient noise spectral level (dB
//!   re 1 µPa²/Hz), B the bandwidth (Hz); SNR = RL − NL (dB);
//! * **Interference** counts as noise (UnetStack's and ns-3 UAN's rule): with receptions of
//!   powers Iⱼ overlapping it, SINR = S/(N + Σ Iⱼ) in linear power;
//! * **Bits**: Eb/N₀ = SINR·B/R at bit rate R; the bit error rate of the modulation at that
//!   Eb/N₀ (coherent BPSK: ½ erfc(√(Eb/N₀)); non-coherent binary FSK, the WHOI Micromodem's
//!   FH-FSK: ½ e^{−Eb/(2N₀)}); a packet of n bits is received when every bit is, with
//!   probability (1 − BER)ⁿ (no coding).
//!
//! Everything is `libm` (pure Rust), so the same range gives the same probability on every
//! CPU (decision B25).

use serde::{Deserialize, Serialize};

/// How the bits are modulated, for their error rate at a given Eb/N₀.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Modulation {
    /// Non-coherent binary FSK: BER = ½ e^{−Eb/(2N₀)} (the default: the WHOI Micromodem's
    /// FH-FSK, the robust low-rate mode of most acoustic modems).
    #[default]
    Fsk,
    /// Coherent BPSK: BER = ½ erfc(√(Eb/N₀)).
    Bpsk,
}

impl Modulation {
    /// The bit error rate at `ebn0` (linear, not dB).
    pub fn bit_error_rate(self, ebn0: f64) -> f64 {
        let ebn0 = ebn0.max(0.0);
        match self {
            Modulation::Fsk => 0.5 * libm::exp(-ebn0 / 2.0),
            Modulation::Bpsk => 0.5 * libm::erfc(libm::sqrt(ebn0)),
        }
    }
}

/// Thorp's absorption at `f_khz`, dB/km.
pub fn thorp_db_per_km(f_khz: f64) -> f64 {
    let f2 = f_khz * f_khz;
    0.11 * f2 / (1.0 + f2) + 44.0 * f2 / (4100.0 + f2) + 2.75e-4 * f2 + 0.003
}

/// Decibels to a power ratio.
pub fn from_db(db: f64) -> f64 {
    libm::pow(10.0, db / 10.0)
}

/// A power ratio in decibels.
pub fn to_db(ratio: f64) -> f64 {
    10.0 * libm::log10(ratio)
}

/// The link budget of every packet on the medium: the modem's and the sea's figures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Acoustics {
    /// The carrier frequency, kHz.
    pub carrier_khz: f64,
    /// The band, Hz.
    pub bandwidth_hz: f64,
    /// SL, dB re 1 µPa at 1 m.
    pub source_level_db: f64,
    /// N₀, the ambient noise spectral level, dB re 1 µPa²/Hz.
    pub noise_level_db: f64,
    /// k of the transmission loss.
    pub spreading: f64,
    /// The modulation.
    pub modulation: Modulation,
}

impl Acoustics {
    /// TL(d), dB.
    pub fn transmission_loss_db(&self, range_m: f64) -> f64 {
        let d = range_m.max(1.0);
        self.spreading * 10.0 * libm::log10(d) + thorp_db_per_km(self.carrier_khz) * d / 1000.0
    }

    /// The noise over the band, dB re 1 µPa².
    pub fn noise_db(&self) -> f64 {
        self.noise_level_db + 10.0 * libm::log10(self.bandwidth_hz)
    }

    /// The received power over `range_m` in units of the band's noise power (the SNR as a
    /// linear ratio): what [`Acoustics::success`] and the capture rule compare.
    pub fn snr(&self, range_m: f64) -> f64 {
        from_db(self.source_level_db - self.transmission_loss_db(range_m) - self.noise_db())
    }

    /// The probability that a packet of `bits` at `bitrate_bps` is received whole, at a
    /// signal of `signal` and interference of `interference` (both in units of the noise,
    /// [`Acoustics::snr`]).
    pub fn success(&self, signal: f64, interference: f64, bits: u32, bitrate_bps: f64) -> f64 {
        let sinr = signal / (1.0 + interference);
        let ber = self
            .modulation
            .bit_error_rate(sinr * self.bandwidth_hz / bitrate_bps);
        if ber >= 1.0 {
            return 0.0;
        }
        libm::exp(f64::from(bits) * libm::log1p(-ber))
    }

    /// The range at which a lone packet of `bits` at `bitrate_bps` gets through with
    /// probability `p` (bisection on the monotone [`Acoustics::success`]; 1 m to 1000 km):
    /// the figure docs/acoustic.md quotes, and what the tests check the formula against.
    pub fn range_for(&self, p: f64, bits: u32, bitrate_bps: f64) -> f64 {
        let at = |d: f64| self.success(self.snr(d), 0.0, bits, bitrate_bps);
        let (mut lo, mut hi) = (1.0_f64, 1.0e6_f64);
        if at(lo) < p {
            return lo;
        }
        if at(hi) >= p {
            return hi;
        }
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if at(mid) >= p {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn modem() -> Acoustics {
        Acoustics {
            carrier_khz: 25.0,
            bandwidth_hz: 5000.0,
            source_level_db: 180.0,
            noise_level_db: 50.0,
            spreading: 1.5,
            modulation: Modulation::Fsk,
        }
    }

    #[test]
    fn thorp_at_known_frequencies() {
        // Thorp's curve: about 0.07 dB/km at 1 kHz, 1.2 dB/km at 10 kHz, 6 dB/km at 25 kHz.
        assert!(
            (thorp_db_per_km(1.0) - 0.0688).abs() < 1e-3,
            "{}",
            thorp_db_per_km(1.0)
        );
        assert!(
            (thorp_db_per_km(10.0) - 1.19).abs() < 0.01,
            "{}",
            thorp_db_per_km(10.0)
        );
        assert!(
            (thorp_db_per_km(25.0) - 6.11).abs() < 0.02,
            "{}",
            thorp_db_per_km(25.0)
        );
    }

    #[test]
    fn the_loss_grows_with_range_and_the_success_falls() {
        let m = modem();
        // 15 log10(1000) + 6.11 = 51.1 dB at 1 km.
        assert!((m.transmission_loss_db(1000.0) - 51.11).abs() < 0.02);
        let (near, far) = (m.snr(100.0), m.snr(5000.0));
        assert!(near > far);
        let p = |d: f64| m.success(m.snr(d), 0.0, 2688, 5000.0);
        assert!(
            p(500.0) > 0.999 && p(20_000.0) < 1e-6,
            "{} {}",
            p(500.0),
            p(20_000.0)
        );
        // Interference costs: the same signal under an interferer as loud as it.
        assert!(m.success(m.snr(4000.0), m.snr(4000.0), 2688, 5000.0) < p(4000.0));
    }

    #[test]
    fn the_half_range_has_the_snr_the_ber_formula_asks_for() {
        let m = modem();
        let bits = 2688;
        let d50 = m.range_for(0.5, bits, 5000.0);
        // (1 − BER)^n = ½ ⇒ BER = 1 − 2^{−1/n}; FSK: Eb/N0 = −2 ln(2 BER); B = R here.
        let ber = 1.0 - libm::pow(2.0, -1.0 / f64::from(bits));
        let ebn0 = -2.0 * libm::log(2.0 * ber);
        assert!((to_db(m.snr(d50)) - to_db(ebn0)).abs() < 1e-6, "{d50}");
        assert!((m.success(m.snr(d50), 0.0, bits, 5000.0) - 0.5).abs() < 1e-9);
        // BPSK needs about 3 dB less, so it reaches farther.
        let bpsk = Acoustics {
            modulation: Modulation::Bpsk,
            ..m
        };
        assert!(bpsk.range_for(0.5, bits, 5000.0) > d50);
    }
}
