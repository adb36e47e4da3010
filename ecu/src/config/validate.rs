//! Range and stability checks, run once when a configuration is loaded: nothing downstream
//! sees an unchecked value.

use super::{
    ActuatorCompensationConfig, CompensationKind, ConfigError, ControllerKind, EcuConfig,
    EstimatorKind, ObserverKind,
};
use crate::compensation::DeadZoneInverse;
use crate::controller::ObserverForm;
use config_check::{Checker, Range};

impl ActuatorCompensationConfig {
    /// Validates and builds the compensator (`None` for kind = none); `origin` names the file
    /// in errors.
    pub fn build_in(&self, origin: &str) -> Result<Option<DeadZoneInverse>, ConfigError> {
        let c = Checker::new(origin).section("actuator_compensation");
        c.f64("m", self.m, Range::closed(1e-3, 1e3))?;
        c.f64("b_l", self.b_l, Range::closed(-1e3, 0.0))?;
        c.f64("b_r", self.b_r, Range::closed(0.0, 1e3))?;
        c.f64("blend", self.blend, Range::closed(1e-6, 1e3))?;
        c.f64("adapt_gain", self.adapt_gain, Range::closed(0.0, 1.0))?;
        let inv = DeadZoneInverse::new(self.m, self.b_l, self.b_r, self.blend)
            .map_err(|e| c.invalid(e.param, e.value, e.allowed))?;
        Ok(match self.kind {
            CompensationKind::None => None,
            CompensationKind::DeadZoneInverse => Some(inv),
        })
    }

    /// [`Self::build_in`] for a table built in code.
    pub fn build(&self) -> Result<Option<DeadZoneInverse>, ConfigError> {
        self.build_in(ORIGIN)
    }
}

/// The origin named in errors of a configuration built in code.
const ORIGIN: &str = "EcuConfig";

impl EcuConfig {
    /// Checks every value and the discrete-time stability of the gains.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_as(ORIGIN)
    }

    /// [`Self::validate`], naming `origin` (the file) in errors.
    pub fn validate_as(&self, origin: &str) -> Result<(), ConfigError> {
        let top = Checker::new(origin);
        top.int("period_us", self.period_us, Range::closed(100, 100_000))?;
        let dt = self.dt();
        let c = &self.controller;
        let k = top.section("controller");
        k.f64("k0", c.k0, Range::closed(1e-6, 1e6))?;
        k.f64("m_s0", c.m_s0, Range::closed(1e-3, 1e5))?;
        k.f64("k_s0", c.k_s0, Range::closed(0.0, 1e8))?;
        k.f64("b_s0", c.b_s0, Range::closed(0.0, 1e7))?;
        k.f64("k1", c.k1, Range::closed(0.0, 1e4))?;
        k.f64("S", c.s, Range::closed(0.0, 1e4))?;
        k.f64("w", c.w, Range::closed(1e-3, 1e7))?;
        k.f64("d1_lead_s", c.d1_lead_s, Range::closed(0.0, dt))?;
        k.f64(
            "observer_damping",
            c.observer_damping,
            Range::closed(0.05, 10.0),
        )?;
        let nyquist_rad_s = 0.5 * std::f64::consts::TAU / dt;
        k.f64(
            "observer_hop_rad_s",
            c.observer_hop_rad_s,
            Range::closed(1.0, nyquist_rad_s),
        )?;
        k.f64(
            "observer_hop_damping",
            c.observer_hop_damping,
            Range::closed(0.001, 2.0),
        )?;
        k.f64("observer_q_hop", c.observer_q_hop, Range::closed(0.0, 1e12))?;
        k.f64(
            "observer_q_drift",
            c.observer_q_drift,
            Range::closed(1e-6, 1e12),
        )?;
        k.f64(
            "observer_q_min",
            c.observer_q_min,
            Range::closed(1e-6, 1e12),
        )?;
        k.f64(
            "observer_q_max",
            c.observer_q_max,
            Range::closed(c.observer_q_min * 2.0, 1e12),
        )?;
        k.f64(
            "observer_severity_s",
            c.observer_severity_s,
            Range::closed(10.0 * dt, 100.0),
        )?;
        k.f64("skyhook_c", c.skyhook_c, Range::closed(0.0, 1e6))?;
        k.f64("gain_ratio_min", c.gain_ratio_min, Range::closed(0.01, 1.0))?;
        k.f64(
            "gain_ratio_max",
            c.gain_ratio_max,
            Range::closed(1.0, 100.0),
        )?;
        let e = &self.estimator;
        let s = top.section("estimator");
        s.f64(
            "differentiator_hz",
            e.differentiator_hz,
            Range::closed(0.1, 0.5e6 / self.period_us as f64),
        )?;
        s.f64(
            "position_step_m",
            e.position_step_m,
            Range::closed(0.0, 1e-2),
        )?;
        s.f64(
            "accel_noise_density",
            e.accel_noise_density,
            Range::closed(0.0, 1.0),
        )?;
        s.f64("accel_band_hz", e.accel_band_hz, Range::closed(0.0, 1e5))?;
        s.f64("accel_step", e.accel_step, Range::closed(0.0, 1.0))?;
        s.f64("q_disturbance", e.q_disturbance, Range::closed(1e-9, 1e12))?;
        if c.kind == ControllerKind::LdoSmc
            && e.kind == EstimatorKind::Differentiator
            && c.observer != ObserverKind::Paper
        {
            return Err(k
                .invalid(
                    "observer",
                    format_args!("{:?}", c.observer),
                    "\"paper\" with estimator.kind = \"differentiator\" (no accelerometer)",
                )
                .into());
        }
        let l = top.section("limits");
        l.f64("v_max", self.limits.v_max, Range::closed(1e-3, 2000.0))?;
        l.f64(
            "rate_max_per_s",
            self.limits.rate_max_per_s,
            Range::closed(1e-3, 1e9),
        )?;
        let s = &self.supervisor;
        let v = top.section("supervisor");
        v.int(
            "init_good_frames",
            s.init_good_frames,
            Range::closed(1, 10_000),
        )?;
        v.int("max_hold_cycles", s.max_hold_cycles, Range::closed(0, 100))?;
        v.int(
            "t_safe_us",
            s.t_safe_us,
            Range::closed(self.period_us, 10_000_000),
        )?;
        v.int(
            "recover_good_frames",
            s.recover_good_frames,
            Range::closed(1, 100_000),
        )?;
        v.int(
            "max_frame_age_us",
            s.max_frame_age_us,
            Range::closed(1, 1_000_000),
        )?;
        v.int(
            "deadline_slack_us",
            s.deadline_slack_us,
            Range::closed(0, self.period_us),
        )?;
        let m = &self.monitor;
        let n = top.section("monitor");
        n.f64(
            "innovation_threshold",
            m.innovation_threshold,
            Range::closed(1.0, 1e9),
        )?;
        n.f64(
            "innovation_time_constant_frames",
            m.innovation_time_constant_frames,
            Range::closed(1.0, 1e4),
        )?;
        n.int("settle_frames", m.settle_frames, Range::closed(0, 100_000))?;
        n.f64(
            "max_position_rate_mps",
            m.max_position_rate_mps,
            Range::closed(1e-3, 100.0),
        )?;
        n.f64(
            "max_accel_step_mps2",
            m.max_accel_step_mps2,
            Range::closed(1e-3, 1e3),
        )?;
        n.int("frozen_frames", m.frozen_frames, Range::closed(0, 100_000))?;
        n.int(
            "saturation_max_ms",
            m.saturation_max_ms,
            Range::closed(1, 100_000),
        )?;
        n.int("recover_ms", m.recover_ms, Range::closed(0, 600_000))?;
        n.int("sender_window", m.sender_window, Range::closed(1, 64))?;
        n.int(
            "sender_conflicts",
            m.sender_conflicts,
            Range::closed(0, u64::from(m.sender_window)),
        )?;
        n.int(
            "sender_min_interval_us",
            m.sender_min_interval_us,
            Range::closed(0, self.period_us),
        )?;
        n.int(
            "sender_clear_frames",
            m.sender_clear_frames,
            Range::closed(1, 1_000_000),
        )?;
        n.int(
            "max_degrades_per_100ms",
            m.max_degrades_per_100ms,
            Range::closed(0, 100_000),
        )?;
        n.int("flap_clear_ms", m.flap_clear_ms, Range::closed(0, 600_000))?;
        n.f64("safe_ramp_ms", m.safe_ramp_ms, Range::closed(0.0, 10_000.0))?;
        let rt = top.section("realtime");
        rt.int(
            "sched_fifo_priority",
            self.realtime.sched_fifo_priority,
            Range::closed(0, 99),
        )?;
        if let Some(cpu) = self.realtime.cpu {
            rt.int("cpu", cpu, Range::closed(0, 1023))?; // CPU_SETSIZE
        }
        if let Some(a) = &self.actuator_compensation {
            a.build_in(origin)?;
        }
        if c.kind == ControllerKind::LdoSmc {
            self.check_stability(origin)?;
        }
        Ok(())
    }

    fn check_stability(&self, origin: &str) -> Result<(), ConfigError> {
        let p = self.ldo_params();
        let dt = self.dt();
        let gr = (
            self.controller.gain_ratio_min,
            self.controller.gain_ratio_max,
        );
        let r = crate::stability::check_controller(&self.ldo_smc(), gr);
        if r.spectral_radius < 1.0 {
            return Ok(());
        }
        let why = if self.form() == ObserverForm::Paper {
            format!(
                ": eq (32) integrated at T makes d1_hat a filter with pole 1 - wT = {:.1}, \
                 outside the unit circle unless wT < 2 (here wT = {:.1}; at gain ratio {:.2})",
                1.0 - p.w * dt,
                p.w * dt,
                r.worst_gamma
            )
        } else {
            format!(" at actuator-gain ratio {:.2}", r.worst_gamma)
        };
        let suggestion = match crate::stability::max_stable_w(&p, self.form(), dt, gr, 1.0) {
            Some(w) => format!(
                "stable for w <= {w:.0} 1/s at this period (the paper-fit reading is w = 900, \
                 an observer pole of 900 rad/s), or a period <= {:.1} us for this w",
                crate::stability::max_stable_period_us(&p, self.form(), gr).unwrap_or(0.0)
            ),
            None => "no w is stable with these k1, S at this period".to_string(),
        };
        Err(ConfigError::Unstable {
            origin: origin.to_string(),
            period_us: self.period_us,
            w: p.w,
            radius: r.spectral_radius,
            why,
            suggestion,
        })
    }
}

#[cfg(test)]
mod tests {
    use crate::config::{CompensationKind, ConfigError, EcuConfig, ObserverKind};
    use crate::controller::{InternalModel, ObserverForm};

    #[test]
    fn unknown_key_and_bad_value_are_named() {
        let e = EcuConfig::from_toml_str("[controller]\nwx = 3\n", "t.toml").unwrap_err();
        assert!(e.to_string().contains("wx"), "{e}");
        let e = EcuConfig::from_toml_str("[controller]\nk1 = -1.0\n", "t.toml").unwrap_err();
        assert_eq!(
            e.to_string(),
            "t.toml: controller.k1 = -1: must be in 0 <= x <= 10000"
        );
    }

    #[test]
    fn internal_model_is_the_shipped_observer_and_its_keys_are_checked() {
        let car = EcuConfig::car();
        assert_eq!(car.controller.observer, ObserverKind::InternalModel);
        assert_eq!(car.ldo_smc().form(), ObserverForm::InternalModel);
        // Measurement noise from the accelerometer's data (density, band, step).
        let r = car.internal_model().r;
        assert!((r - InternalModel::accel_variance(1e-3, 500.0, 1e-4)).abs() < 1e-15);
        for (key, bad) in [
            ("observer_hop_damping", "0.0"),
            ("observer_hop_rad_s", "5000.0"),
            ("observer_q_drift", "-1.0"),
            ("observer_q_hop", "nan"),
        ] {
            let text = format!("[controller]\n{key} = {bad}\n");
            let e = EcuConfig::from_toml_str(&text, "t.toml").unwrap_err();
            assert!(e.to_string().contains(&format!("controller.{key}")), "{e}");
        }
        // A drift model far too fast for the hold interval is refused by the stability check.
        let e = EcuConfig::from_toml_str("[controller]\nobserver_q_drift = 1e12\n", "t.toml")
            .unwrap_err();
        assert!(matches!(e, ConfigError::Unstable { .. }), "{e}");
    }

    #[test]
    fn actuator_compensation_is_validated_and_built() {
        let on = EcuConfig::rig().with_compensation_kind(CompensationKind::DeadZoneInverse);
        on.validate().unwrap();
        let inv = on.compensation().unwrap();
        assert_eq!(
            (inv.m(), inv.b_l(), inv.b_r(), inv.blend()),
            (1.8, -3.0, 2.0, 0.05)
        );
        assert_eq!(on.build_core().compensation, Some(inv));
        assert_eq!(EcuConfig::rig().build_core().compensation, None);
        let text = "[actuator_compensation]\nkind = \"dead-zone-inverse\"\nm = 1.5\nb_l = -1.0\nb_r = 0.5\n";
        let c = EcuConfig::from_toml_str(text, "t.toml").unwrap();
        assert_eq!(
            c.compensation().unwrap().blend(),
            0.05,
            "blend defaults to 0.05"
        );
        for (key, bad) in [
            ("m", "0.0"),
            ("m", "nan"),
            ("b_l", "1.0"),
            ("b_r", "-0.5"),
            ("b_r", "inf"),
            ("blend", "0.0"),
            ("blend", "-1.0"),
            ("adapt_gain", "1.5"),
            ("adapt_gain", "-0.1"),
            ("adapt_gain", "nan"),
        ] {
            let mut t = String::from("[actuator_compensation]\nkind = \"dead-zone-inverse\"\n");
            for (k, v) in [
                ("m", "1.8"),
                ("b_l", "-3.0"),
                ("b_r", "2.0"),
                ("blend", "0.05"),
                ("adapt_gain", "0.5"),
            ] {
                let v = if k == key { bad } else { v };
                t.push_str(&format!("{k} = {v}\n"));
            }
            let e = EcuConfig::from_toml_str(&t, "t.toml").unwrap_err();
            let msg = e.to_string();
            assert!(
                msg.contains(&format!("t.toml: actuator_compensation.{key} = ")),
                "{msg}"
            );
        }
        // Bad values are refused even while the compensation is off.
        let e = EcuConfig::from_toml_str(
            "[actuator_compensation]\nkind = \"none\"\nm = -1.0\nb_l = -3.0\nb_r = 2.0\n",
            "t.toml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("actuator_compensation.m"), "{e}");
        // Unknown keys and kinds are named; the bounds are required.
        let e = EcuConfig::from_toml_str(
            "[actuator_compensation]\nkind = \"dead-zone-inverse\"\nm = 1.8\nb_l = -3.0\nb_r = 2.0\nwidth = 1.0\n",
            "t.toml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("width"), "{e}");
        let e = EcuConfig::from_toml_str(
            "[actuator_compensation]\nkind = \"inverse\"\nm = 1.8\nb_l = -3.0\nb_r = 2.0\n",
            "t.toml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("inverse"), "{e}");
        let e = EcuConfig::from_toml_str(
            "[actuator_compensation]\nkind = \"dead-zone-inverse\"\nm = 1.8\nb_l = -3.0\n",
            "t.toml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("b_r"), "{e}");
    }

    #[test]
    fn round_trips_through_toml() {
        let c = EcuConfig::rig();
        let t = toml::to_string(&c).unwrap();
        assert_eq!(EcuConfig::from_toml_str(&t, "x").unwrap(), c);
    }
}
