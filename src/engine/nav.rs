//! The navigation core: increments in; coarse alignment, strapdown, the
//! Kalman filter with zero-velocity updates while still, closed-loop
//! feedback, and the step bookkeeping for observability. Pure and
//! synchronous; the [`super::Engine`] feeds it from the front-end.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::align::CoarseAlign;
use super::config::EngineConfig;
use super::config::FilterModel;
use super::earth::Earth;
use super::event::Event;
use super::filter::kalman::{Consider, Kalman};
use super::filter::model::{
    accel_error_m_s2, consider_accel_matrix, ConsiderAccum, ConsiderVec, Params, PhiC, RateHistory, StateVec,
    TransitionAccum, ARM, DK, DV, EPS, KA, MA, MIS, N, NABLA, NC, NN, N_PAPER, PHI, TAU,
};
use super::strapdown::Strapdown;
use super::units::*;

/// One navigation increment, as the front-end delivers it.
pub type Inc = super::frontend::NavIncrement;

/// Bookkeeping of one path step, as found in the data.
#[derive(Debug, Clone, PartialEq)]
pub struct StepStats {
    pub index: usize,
    pub t_start_s: f64,
    pub t_end_s: f64,
    /// The body axis that pointed up in this step's dwells.
    pub up_body: Option<Vector3<f64>>,
    pub var_start: StateVec,
    pub var_end: StateVec,
    pub lost_samples: u64,
    /// What bridged gaps put into the attitude and velocity errors: the
    /// sum of the injected variances (all three axes), rad^2 and (m/s)^2.
    pub injected: Injected,
    pub still_s: f64,
    pub moving_s: f64,
}

/// Variance injected by bridged gaps, and gaps that restarted the navigation.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Injected {
    pub attitude_var_rad2: f64,
    pub velocity_var_m2_s2: f64,
    pub restarts: u64,
}

impl Injected {
    fn add(&mut self, o: &Injected) {
        self.attitude_var_rad2 += o.attitude_var_rad2;
        self.velocity_var_m2_s2 += o.velocity_var_m2_s2;
        self.restarts += o.restarts;
    }

    fn sub(&mut self, o: &Injected) {
        self.attitude_var_rad2 = (self.attitude_var_rad2 - o.attitude_var_rad2).max(0.0);
        self.velocity_var_m2_s2 = (self.velocity_var_m2_s2 - o.velocity_var_m2_s2).max(0.0);
        self.restarts = self.restarts.saturating_sub(o.restarts);
    }
}

#[derive(Debug, Clone)]
struct MotionStart {
    t_s: f64,
    var: StateVec,
    lost_samples: u64,
    injected: Injected,
    still_s: f64,
    moving_s: f64,
}

#[derive(Debug, Clone)]
enum Mode {
    Aligning,
    Navigating,
}

/// Derived, SI tuning.
#[derive(Debug, Clone)]
struct Tuning {
    kf_every: u32,
    coarse_align_s: f64,
    min_align_s: f64,
    r_var: f64,
    /// Process noise spectral densities per state (variance per second).
    q_rate: StateVec,
    p0: StateVec,
    /// The `[filter]` priors, before a stage-1 record replaces some
    /// (`start_accel_from_stage1`): the reference of the unobservable verdict.
    p0_config: StateVec,
    step_cos: f64,
    estimate_interval_s: f64,
    model: FilterModel,
}

impl Tuning {
    fn new(cfg: &EngineConfig) -> Self {
        let f = &cfg.filter;
        let kf_every = ((f.nav_rate_hz / f.kf_rate_hz).round() as u32).max(1);
        let vrw = cfg.imu.vrw_ug_rthz * UG_M_S2; // m/s^2/sqrt(Hz) = m/s/sqrt(s)
        let arw = cfg.imu.arw_deg_rth * DEG / 60.0; // rad/sqrt(s)
        let per_h = 1.0 / 3600.0;
        let mut q = StateVec::zeros();
        let mut p0 = StateVec::zeros();
        for i in 0..3 {
            q[DV.start + i] = vrw * vrw;
            q[PHI.start + i] = arw * arw;
            q[NABLA.start + i] = (f.walk_accel_bias_m_s2_rth).powi(2) * per_h;
            q[EPS.start + i] = (f.walk_gyro_bias_deg_h_rth * DEG_H).powi(2) * per_h;
            q[DK.start + i] = (f.walk_scale_factor_ppm_rth * PPM).powi(2) * per_h;
            p0[DV.start + i] = f.prior_velocity_m_s.powi(2);
            p0[PHI.start + i] = (f.prior_level_arcsec * ARCSEC).powi(2);
            p0[NABLA.start + i] = f.prior_accel_bias_m_s2.powi(2);
            p0[EPS.start + i] = (f.prior_gyro_bias_deg_h * DEG_H).powi(2);
            p0[DK.start + i] = (f.prior_scale_factor_ppm * PPM).powi(2);
        }
        p0[PHI.start + 2] = (f.prior_heading_deg * DEG).powi(2);
        for k in 0..6 {
            q[MIS.start + k] = (f.walk_misalignment_arcsec_rth * ARCSEC).powi(2) * per_h;
            p0[MIS.start + k] = (f.prior_misalignment_arcsec * ARCSEC).powi(2);
        }
        // `paper21` holds the accelerometer states at zero with zero
        // variance: they never move, and the filter is the paper's exactly.
        if f.model == FilterModel::Extended {
            for i in 0..3 {
                q[KA.start + i] = (f.walk_scale_factor_ppm_rth * PPM).powi(2) * per_h;
                p0[KA.start + i] = (f.prior_accel_scale_factor_ppm * PPM).powi(2);
                q[MA.start + i] = (f.walk_misalignment_arcsec_rth * ARCSEC).powi(2) * per_h;
                p0[MA.start + i] = (f.prior_accel_misalignment_arcsec * ARCSEC).powi(2);
            }
            for k in 0..ARM.len {
                p0[ARM.start + k] = f.prior_accel_lever_arm_m.powi(2);
            }
            p0[TAU.start] = f.prior_accel_time_delay_s.powi(2);
        }
        Self {
            kf_every,
            coarse_align_s: f.coarse_align_s,
            min_align_s: f.min_align_s,
            r_var: f.zupt_sigma_m_s.powi(2),
            q_rate: q,
            p0,
            p0_config: p0,
            step_cos: f.step_up_change_deg.to_radians().cos(),
            estimate_interval_s: f.estimate_interval_s,
            model: f.model,
        }
    }
}

/// Seconds of stillness before a dwell's up-axis is trusted.
const SETTLED_STILL_S: f64 = 1.0;

/// The consider analysis of an applied stage-1 record (see [`Consider`]).
#[derive(Debug, Clone)]
struct ConsiderState {
    con: Consider,
    acc: ConsiderAccum,
}

#[derive(Debug, Clone)]
pub struct NavCore {
    earth: Earth,
    tune: Tuning,
    /// The sensor compensation in use (= the estimate: the error state is
    /// fed back after every update).
    pub comp: Params,
    comp_inv: Matrix3<f64>,
    /// `(I + dKa + Ma)^-1` of the compensation (extended model).
    accel_inv: Matrix3<f64>,
    /// The compensated body rates before (size-effect angular acceleration).
    comp_rates: RateHistory,
    mode: Mode,
    align: CoarseAlign,
    align_buf: Vec<Inc>,
    pub alignments: u32,
    sd: Option<Strapdown>,
    pub kf: Kalman,
    /// Only with a stage-1 record applied (or `paper21` with the data
    /// sheet's accelerometer uncertainty): nothing is spent on it otherwise.
    consider: Option<ConsiderState>,
    /// The consider parameters are the data sheet's, not a stage-1 record's.
    pub consider_from_data_sheet: bool,
    acc: TransitionAccum,
    acc_all_still: bool,
    pub steps: Vec<StepStats>,
    motion_start: Option<MotionStart>,
    was_still: bool,
    still_run_s: f64,
    pub last_t_s: f64,
    pub increments: u64,
    pub zupts: u64,
    /// The velocity (ENU, m/s) the latest zero-velocity update saw: its
    /// residual. `None` after a filter step without one (moving).
    pub last_zupt_residual_m_s: Option<[f64; 3]>,
    pub lost_samples: u64,
    /// Over the whole pass.
    pub injected: Injected,
    /// Injected noise waiting for the next filter step (nav frame).
    pending_noise: (Matrix3<f64>, Matrix3<f64>),
    next_estimate_t_s: f64,
    /// Emit an `Estimate` at the next opportunity.
    pub estimate_due: bool,
    pending_boundary: Option<(f64, usize)>,
}

impl NavCore {
    /// `comp` is the compensation to start from (zero on a first pass, the
    /// previous pass's estimate on the next).
    pub fn new(cfg: &EngineConfig, comp: Params) -> Self {
        let tune = Tuning::new(cfg);
        let cap = (cfg.filter.coarse_align_s * cfg.filter.nav_rate_hz * 1.1) as usize + 16;
        let kf = Kalman::new(&tune.p0);
        let mut s = Self {
            earth: Earth::new(&cfg.site),
            comp,
            comp_inv: Matrix3::identity(),
            accel_inv: Matrix3::identity(),
            comp_rates: RateHistory::default(),
            mode: Mode::Aligning,
            align: CoarseAlign::default(),
            align_buf: Vec::with_capacity(cap),
            alignments: 0,
            sd: None,
            kf,
            consider: None,
            consider_from_data_sheet: false,
            acc: TransitionAccum::default(),
            acc_all_still: true,
            steps: vec![StepStats {
                index: 0,
                t_start_s: f64::NAN,
                t_end_s: f64::NAN,
                up_body: None,
                var_start: tune.p0,
                var_end: tune.p0,
                lost_samples: 0,
                injected: Injected::default(),
                still_s: 0.0,
                moving_s: 0.0,
            }],
            tune,
            motion_start: None,
            was_still: false,
            still_run_s: 0.0,
            last_t_s: f64::NAN,
            increments: 0,
            zupts: 0,
            last_zupt_residual_m_s: None,
            lost_samples: 0,
            injected: Injected::default(),
            pending_noise: (Matrix3::zeros(), Matrix3::zeros()),
            next_estimate_t_s: f64::NAN,
            estimate_due: false,
            pending_boundary: None,
        };
        s.update_comp_inv();
        s
    }

    /// Carry the sensitivity to the applied stage-1 record's residual
    /// accelerometer scale factor and misalignment (variances `var_c`, SI)
    /// beside the filter, from the start of the pass.
    pub fn enable_consider(&mut self, var_c: ConsiderVec) {
        self.consider = Some(ConsiderState { con: Consider::new(var_c), acc: ConsiderAccum::default() });
    }

    /// Extended model with a stage-1 record: the accelerometer scale-factor
    /// and misalignment states start from the record (which the front-end
    /// applies, so at zero residual) with its variances (SI), in place of
    /// the consider analysis.
    pub fn start_accel_from_stage1(&mut self, var_ka: [f64; 3], var_ma: [f64; 3]) {
        for i in 0..3 {
            self.tune.p0[KA.start + i] = var_ka[i];
            self.tune.p0[MA.start + i] = var_ma[i];
        }
        self.kf = Kalman::new(&self.tune.p0);
        self.steps[0].var_start = self.tune.p0;
        self.steps[0].var_end = self.tune.p0;
    }

    pub fn model(&self) -> FilterModel {
        self.tune.model
    }

    /// The states in use: the paper's 21, or all.
    pub fn active_states(&self) -> std::ops::Range<usize> {
        match self.tune.model {
            FilterModel::Paper21 => 0..N_PAPER,
            FilterModel::Extended => 0..N,
        }
    }

    /// The consider analysis, when a stage-1 record is applied.
    pub fn consider(&self) -> Option<&Consider> {
        self.consider.as_ref().map(|c| &c.con)
    }

    /// Each state's variance from the filter alone (`P`).
    pub fn filter_var(&self) -> StateVec {
        self.kf.diag()
    }

    /// Each state's variance with the stage-1 record's uncertainty:
    /// `diag(P + S Var_c S^T)`; `P`'s alone without a record.
    pub fn total_var(&self) -> StateVec {
        match &self.consider {
            None => self.kf.diag(),
            Some(c) => self.kf.diag() + c.con.diag(),
        }
    }

    pub fn prior_var(&self) -> &StateVec {
        &self.tune.p0
    }

    /// The `[filter]` priors, whatever a stage-1 record started from: what
    /// the unobservable verdict compares a final sigma with. A state that
    /// starts from stage 1's sigma was measured (by stage 1), so it is not
    /// unobservable merely because stage 2 did not shrink it 5x more.
    pub fn config_prior_var(&self) -> &StateVec {
        &self.tune.p0_config
    }

    pub fn is_aligned(&self) -> bool {
        matches!(self.mode, Mode::Navigating)
    }

    pub fn earth(&self) -> &Earth {
        &self.earth
    }

    fn update_comp_inv(&mut self) {
        let k = Matrix3::identity() + self.comp.gyro_matrix();
        self.comp_inv = k.try_inverse().unwrap_or_else(Matrix3::identity);
        let a = Matrix3::identity() + self.comp.accel_matrix();
        self.accel_inv = a.try_inverse().unwrap_or_else(Matrix3::identity);
    }

    /// The increment with the current estimates removed. `rates` carries
    /// the compensated rates (for the size effect's angular acceleration)
    /// from increment to increment.
    fn compensate_with(&self, inc: &Inc, rates: &mut RateHistory) -> Inc {
        let mut c = *inc;
        c.dtheta_rad = self.comp_inv * (inc.dtheta_rad - self.comp.eps_rad_s * inc.dt_s);
        if self.tune.model == FilterModel::Paper21 {
            c.dv_m_s = inc.dv_m_s - self.comp.nabla_m_s2 * inc.dt_s;
            return c;
        }
        // f = (I + dKa + Ma)^-1 f_meas - size effect - tau w x f - nabla
        // (first order; `filter::model`, "The extended model").
        let dt = inc.dt_s;
        let w = c.dtheta_rad / dt;
        let w_dot = rates.w_dot(&w, dt);
        let f = self.accel_inv * inc.dv_m_s / dt;
        let kinematic = Params {
            arm_y_m: self.comp.arm_y_m,
            arm_z_m: self.comp.arm_z_m,
            tau_s: self.comp.tau_s,
            ..Params::default()
        };
        c.dv_m_s = (f - accel_error_m_s2(&kinematic, &f, &w, &w_dot) - self.comp.nabla_m_s2) * dt;
        c
    }

    /// [`Self::compensate_with`] for an increment outside the running
    /// sequence (a still alignment dwell: no angular acceleration).
    fn compensate(&self, inc: &Inc) -> Inc {
        self.compensate_with(inc, &mut RateHistory::default())
    }

    pub fn push(&mut self, inc: &Inc, events: &mut Vec<Event>) {
        if !(inc.dt_s > 0.0 && inc.dt_s.is_finite()) {
            return;
        }
        self.increments += 1;
        self.last_t_s = inc.t_s;
        if self.steps[0].t_start_s.is_nan() {
            self.steps[0].t_start_s = inc.t_s - inc.dt_s;
            self.next_estimate_t_s = inc.t_s + self.tune.estimate_interval_s;
        }
        self.lost_samples += inc.lost_samples as u64;
        let cur = self.steps.last_mut().expect("one step");
        cur.lost_samples += inc.lost_samples as u64;
        if let Some(m) = self.motion_start.as_mut() {
            m.lost_samples += inc.lost_samples as u64;
        }
        if inc.still != self.was_still {
            events.push(Event::Stillness { t_s: inc.t_s, still: inc.still });
        }
        if inc.gap {
            self.record_injected(Injected { restarts: 1, ..Default::default() });
        }
        if inc.gap || !inc.gyro_valid {
            if self.is_aligned() {
                let why = if inc.gap { "a gap too long to bridge" } else { "gyro data marked invalid" };
                events.push(Event::Warning {
                    t_s: inc.t_s,
                    message: format!(
                        "{why}: navigation re-aligns at the next still dwell; parameter estimates are kept"
                    ),
                });
            }
            self.mode = Mode::Aligning;
            self.align = CoarseAlign::default();
            self.align_buf.clear();
            self.acc.reset();
            self.comp_rates = RateHistory::default();
            self.pending_noise = (Matrix3::zeros(), Matrix3::zeros());
            if let Some(c) = self.consider.as_mut() {
                c.acc.clear();
            }
            self.acc_all_still = true;
            if !inc.gyro_valid {
                self.track_stillness(inc, false);
                return;
            }
        }
        let mut rates = self.comp_rates;
        let c = self.compensate_with(inc, &mut rates);
        self.comp_rates = rates;
        match self.mode {
            Mode::Aligning => {
                if inc.still {
                    self.align.add(&c.dtheta_rad, &c.dv_m_s, c.dt_s);
                    // Raw: compensated when navigated, with the compensation of that moment.
                    self.align_buf.push(*inc);
                    if self.align.duration_s >= self.tune.coarse_align_s {
                        self.finish_alignment(events);
                    }
                } else if self.align.duration_s >= self.tune.min_align_s {
                    self.finish_alignment(events);
                    if self.is_aligned() {
                        self.nav_step(&c, events);
                    }
                } else {
                    self.align = CoarseAlign::default();
                    self.align_buf.clear();
                }
            }
            Mode::Navigating => self.nav_step(&c, events),
        }
        if !self.is_aligned() {
            self.track_stillness(inc, false);
        }
        if inc.t_s >= self.next_estimate_t_s {
            self.next_estimate_t_s += self.tune.estimate_interval_s
                * ((inc.t_s - self.next_estimate_t_s) / self.tune.estimate_interval_s).floor().max(0.0)
                + self.tune.estimate_interval_s;
            self.estimate_due = true;
        }
    }

    fn finish_alignment(&mut self, events: &mut Vec<Event>) {
        let q = match self.align.solve() {
            Ok(q) => q,
            Err(e) => {
                events.push(Event::Warning { t_s: self.last_t_s, message: e.to_string() });
                self.align = CoarseAlign::default();
                self.align_buf.clear();
                return;
            }
        };
        let t_start = self.align_buf.first().map(|i| i.t_s - i.dt_s).unwrap_or(self.last_t_s);
        self.sd = Some(Strapdown::new(&self.earth, q));
        if self.alignments > 0 {
            let mut nav = [0.0; NN];
            nav.copy_from_slice(&self.tune.p0.as_slice()[..NN]);
            self.kf.reset_navigation(&nav);
        }
        if self.consider.is_some() {
            let s_nav = self.alignment_sensitivity(&q);
            if let Some(c) = self.consider.as_mut() {
                c.con.reset_navigation(&s_nav);
            }
        }
        self.alignments += 1;
        self.mode = Mode::Navigating;
        let c = q.to_rotation_matrix();
        let up = c.matrix().row(2).transpose();
        let (roll, pitch, yaw) = q.euler_angles();
        events.push(Event::Aligned {
            t_s: self.last_t_s,
            duration_s: self.align.duration_s,
            up_body: [up[0], up[1], up[2]],
            roll_deg: roll.to_degrees(),
            pitch_deg: pitch.to_degrees(),
            yaw_deg: yaw.to_degrees(),
        });
        tracing::debug!(t_s = self.last_t_s, from_s = t_start, "coarse alignment done");
        // The dwell's increments are navigated and filtered too: no data is
        // spent on alignment alone.
        let buf = std::mem::take(&mut self.align_buf);
        for inc in &buf {
            let c = self.compensate(inc);
            self.nav_step(&c, events);
        }
        self.align_buf = buf;
        self.align_buf.clear();
        self.align = CoarseAlign::default();
    }

    /// How the coarse alignment's attitude error depends on `c`: the residual
    /// accelerometer error tilts the gravity it levels to (and through the
    /// level, the heading). Central differences of the alignment itself over
    /// the dwell's increments (`dv -> (I +- h E_j) dv`); the velocity starts
    /// at zero whatever `c` is.
    fn alignment_sensitivity(&self, q: &UnitQuaternion<f64>) -> PhiC {
        let h = 1e-6;
        let mut s = PhiC::zeros();
        let comp: Vec<Inc> = self.align_buf.iter().map(|i| self.compensate(i)).collect();
        let solve = |m: &Matrix3<f64>| {
            let mut a = CoarseAlign::default();
            for c in &comp {
                a.add(&c.dtheta_rad, &(c.dv_m_s + m * c.dv_m_s), c.dt_s);
            }
            a.solve().ok()
        };
        for j in 0..NC {
            let mut e = ConsiderVec::zeros();
            e[j] = h;
            let m = consider_accel_matrix(&e);
            if let (Some(qp), Some(qm)) = (solve(&m), solve(&-m)) {
                // C^ = (I - [phi x]) C  =>  phi = axis-angle of C C^T.
                let d = ((q * qp.inverse()).scaled_axis() - (q * qm.inverse()).scaled_axis()) / (2.0 * h);
                s.fixed_view_mut::<3, 1>(PHI.start, j).copy_from(&d);
            }
        }
        s
    }

    fn record_injected(&mut self, i: Injected) {
        self.injected.add(&i);
        self.steps.last_mut().expect("one step").injected.add(&i);
        if let Some(m) = self.motion_start.as_mut() {
            m.injected.add(&i);
        }
    }

    fn nav_step(&mut self, c: &Inc, events: &mut Vec<Event>) {
        if c.lost_samples > 0 {
            // A bridged gap: its uncertainty, body axes, into the nav frame.
            let cbn = self.sd.as_ref().expect("navigating has a strapdown").c_bn();
            let phi = cbn * Matrix3::from_diagonal(&c.lost_dtheta_var_rad2) * cbn.transpose();
            let dv = cbn * Matrix3::from_diagonal(&c.lost_dv_var_m2_s2) * cbn.transpose();
            self.pending_noise.0 += phi;
            self.pending_noise.1 += dv;
            self.record_injected(Injected {
                attitude_var_rad2: c.lost_dtheta_var_rad2.sum(),
                velocity_var_m2_s2: c.lost_dv_var_m2_s2.sum(),
                restarts: 0,
            });
        }
        let sd = self.sd.as_mut().expect("navigating has a strapdown");
        if c.gap {
            sd.break_history();
        }
        let info = sd.update(&c.dtheta_rad, &c.dv_m_s, c.dt_s);
        self.acc.add(&info.c_bn_mid, &c.dtheta_rad, &c.dv_m_s, c.dt_s);
        if let Some(con) = self.consider.as_mut() {
            con.acc.add(&info.c_bn_mid, &c.dv_m_s);
        }
        self.acc_all_still &= c.still;
        if self.acc.count >= self.tune.kf_every {
            self.filter_step();
        }
        self.track_stillness(c, true);
        let _ = events;
    }

    fn filter_step(&mut self) {
        let (phi11, phi12, g11) = self.acc.transition_and_g11(&self.earth.wie_n);
        let q = self.tune.q_rate * self.acc.dt_s;
        self.kf.predict(&phi11, &phi12, &q);
        let (phi_noise, dv_noise) = std::mem::replace(&mut self.pending_noise, (Matrix3::zeros(), Matrix3::zeros()));
        self.kf.add_navigation_noise(&phi_noise, &dv_noise);
        if let Some(c) = self.consider.as_mut() {
            c.con.predict(&phi11, &phi12, &c.acc.transition(&g11));
            c.acc.clear();
        }
        self.last_zupt_residual_m_s = None;
        if self.acc_all_still {
            let sd = self.sd.as_mut().expect("navigating");
            self.last_zupt_residual_m_s = Some(sd.v_n_m_s.into());
            if let Some((dx, k)) = self.kf.zupt_with_gain(&sd.v_n_m_s, self.tune.r_var) {
                if let Some(c) = self.consider.as_mut() {
                    c.con.update(&k);
                }
                self.zupts += 1;
                let dv = Vector3::new(dx[DV.start], dx[DV.start + 1], dx[DV.start + 2]);
                let phi = Vector3::new(dx[PHI.start], dx[PHI.start + 1], dx[PHI.start + 2]);
                sd.correct_velocity(&dv);
                sd.correct_attitude(&phi);
                self.comp.add(&Params::from_state(&dx));
                self.update_comp_inv();
            }
        }
        self.acc.clear();
        self.acc_all_still = true;
    }

    /// Step bookkeeping: a dwell whose up-axis differs from the current
    /// step's starts a new step, back-dated to the start of the motion that
    /// led to it.
    fn track_stillness(&mut self, inc: &Inc, aligned: bool) {
        let dt = inc.dt_s;
        {
            let cur = self.steps.last_mut().expect("one step");
            if inc.still {
                cur.still_s += dt;
            } else {
                cur.moving_s += dt;
            }
        }
        if let Some(m) = self.motion_start.as_mut() {
            if inc.still {
                m.still_s += dt;
            } else {
                m.moving_s += dt;
            }
        }
        if inc.still {
            self.still_run_s += dt;
        } else {
            if self.was_still {
                // still -> moving: remember where this motion began.
                self.motion_start = Some(MotionStart {
                    t_s: inc.t_s - dt,
                    var: self.kf.diag(),
                    lost_samples: inc.lost_samples as u64,
                    injected: Injected::default(),
                    still_s: 0.0,
                    moving_s: dt,
                });
            }
            self.still_run_s = 0.0;
        }
        self.was_still = inc.still;
        if !(aligned && inc.still && self.still_run_s >= SETTLED_STILL_S) {
            return;
        }
        let Some(sd) = self.sd.as_ref() else { return };
        let up_now: Vector3<f64> = sd.c_bn().row(2).transpose();
        let cur = self.steps.last_mut().expect("one step");
        match cur.up_body {
            None => cur.up_body = Some(up_now),
            // A half turn about a horizontal axis (up -> -up) stays in the step.
            Some(up) if up.dot(&up_now).abs() < self.tune.step_cos => {
                if let Some(m) = self.motion_start.take() {
                    cur.t_end_s = m.t_s;
                    cur.var_end = m.var;
                    cur.lost_samples = cur.lost_samples.saturating_sub(m.lost_samples);
                    cur.injected.sub(&m.injected);
                    cur.still_s -= m.still_s;
                    cur.moving_s -= m.moving_s;
                    let index = cur.index + 1;
                    self.steps.push(StepStats {
                        index,
                        t_start_s: m.t_s,
                        t_end_s: f64::NAN,
                        up_body: Some(up_now),
                        var_start: m.var,
                        var_end: m.var,
                        lost_samples: m.lost_samples,
                        injected: m.injected,
                        still_s: m.still_s,
                        moving_s: m.moving_s,
                    });
                    self.pending_boundary = Some((m.t_s, index));
                }
            }
            Some(_) => {
                // Same orientation: the motion (if any) belonged to this step.
                self.motion_start = None;
            }
        }
    }

    /// Close the bookkeeping at the end of the data.
    pub fn finish(&mut self) {
        if self.acc.count > 0 && self.is_aligned() {
            self.filter_step();
        }
        let var = self.kf.diag();
        let t = self.last_t_s;
        let cur = self.steps.last_mut().expect("one step");
        cur.t_end_s = t;
        cur.var_end = var;
    }

    pub fn take_boundary(&mut self) -> Option<(f64, usize)> {
        self.pending_boundary.take()
    }

    pub fn sigma(&self, i: usize) -> f64 {
        self.kf.sigma(i)
    }

    pub fn is_param(i: usize) -> bool {
        (NN..N).contains(&i)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A level unit, body = ENU: an accelerometer misalignment that reads
    /// gravity on x (`Ma_xz`) makes the alignment level to a gravity tilted
    /// east, `phi_N = +Ma_xz`; on y (`Ma_yz`), `phi_E = -Ma_yz`; the z scale
    /// factor tilts nothing; the velocity starts at zero.
    #[test]
    fn alignment_sensitivity_is_the_tilt_of_the_accelerometer_error() {
        let cfg = EngineConfig::default();
        let mut nav = NavCore::new(&cfg, Params::default());
        nav.enable_consider(ConsiderVec::from_element(1e-12));
        let (wie, g) = (nav.earth().wie_n, nav.earth().g_n);
        let dt = 1.0 / cfg.filter.nav_rate_hz;
        let mut events = Vec::new();
        let n = (0.5 * cfg.filter.coarse_align_s / dt) as usize;
        for k in 0..n {
            let inc = Inc {
                t_s: (k + 1) as f64 * dt,
                dt_s: dt,
                dtheta_rad: wie * dt,
                dv_m_s: -g * dt,
                still: true,
                lost_samples: 0,
                gap: false,
                gyro_valid: true,
                lost_dtheta_var_rad2: Vector3::zeros(),
                lost_dv_var_m2_s2: Vector3::zeros(),
            };
            nav.push(&inc, &mut events);
        }
        assert!(!nav.is_aligned());
        let q = nav.align.solve().unwrap();
        assert!(q.angle() < 1e-9);
        let s = nav.alignment_sensitivity(&q);
        let (mis_xz, mis_yz, dka_z) = (4, 6, 2);
        assert!((s[(PHI.start + 1, mis_xz)] - 1.0).abs() < 1e-6, "{s}");
        assert!((s[(PHI.start, mis_yz)] + 1.0).abs() < 1e-6, "{s}");
        assert!(s[(PHI.start, mis_xz)].abs() < 1e-6 && s[(PHI.start + 1, mis_yz)].abs() < 1e-6, "{s}");
        assert!(s.column(dka_z).norm() < 1e-6, "{s}");
        assert_eq!(s.fixed_rows::<3>(DV.start).norm(), 0.0);
    }
}
