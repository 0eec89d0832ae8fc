//! The executor for stage 1: each accelerometer position commanded,
//! confirmed, read back, dwelt at, and re-measured when the data says it moved.

use super::*;

impl Executor<'_> {
    /// Stage 1: one position, re-measured while it is bad (up to
    /// `stage1.max_remeasure` times), then refused with the reason.
    pub(super) async fn stage1_position(&mut self, moves: &[Op], dwell_s: f64) -> Result<(), ExecError> {
        let label0 = format!("P{:02}", self.step + 1);
        let max = self.cfg.stage1.max_remeasure;
        let mut why = String::new();
        for attempt in 0..=max {
            let label = if attempt == 0 { label0.clone() } else { format!("{label0}r{attempt}") };
            if attempt > 0 {
                tracing::warn!(position = %label0, attempt, "{why}: re-measuring the position");
                self.hub.publish(Message::warning(format!(
                    "position {label0}: {why}; re-commanding and measuring it again ({attempt} of {max})"
                )));
                self.report.remeasured.push(Remeasure { position: label0.clone(), reason: why.clone() });
                // A faulted axis is reset and set up again (the client stopped the table).
                let axes = self.table_axes();
                if let Some(t) = self.table.as_deref_mut() {
                    t.prepare(axes).await?;
                }
            }
            match self.stage1_attempt(moves, dwell_s, &label).await {
                Ok(None) => return Ok(()),
                Ok(Some(w)) => why = w,
                // The table refused, faulted or stalled: worth another try; a lost link is not.
                Err(ExecError::Table(e)) if !e.is_link_error() && !matches!(e, TableError::Aborted { .. }) => {
                    why = e.to_string()
                }
                Err(e) => return Err(e),
            }
        }
        if let Some(t) = self.table.as_deref_mut() {
            t.safe_stop().await;
        }
        Err(ExecError::Motion {
            step: self.step + 1,
            reason: format!(
                "stage-1 position {label0}{} is still bad after {max} re-measurement(s) (stage1.max_remeasure): {why}; \
                 check that the unit is bolted down and nothing touches the table, clear any table fault, then run stage 1 again \
                 (the raw capture of the positions measured so far is kept)",
                self.cfg
                    .stage1
                    .positions
                    .get(self.step)
                    .map(|p| format!(" (inner {} deg, outer {} deg)", p.inner_deg, p.outer_deg))
                    .unwrap_or_default()
            ),
        })
    }

    /// Command the position, confirm it, read it back, dwell; `Some(why)`
    /// when the table or the data says the measurement is bad.
    pub(super) async fn stage1_attempt(
        &mut self,
        moves: &[Op],
        dwell_s: f64,
        label: &str,
    ) -> Result<Option<String>, ExecError> {
        for op in moves {
            self.run_op(op).await?;
        }
        let two_axes = self.cfg.table.axes >= 2;
        let (shared, c0, spec) = match (&self.stage1, self.cfg.stage1.positions.get(self.step)) {
            (Some((sh, c0s)), Some(spec)) if self.step < c0s.len() => (sh.clone(), c0s[self.step], spec.clone()),
            _ => {
                return Err(ExecError::Motion {
                    step: self.step + 1,
                    reason: "the path is not the [stage1] positions".into(),
                })
            }
        };
        // The table-reported attitude: the angles read back once in position.
        let Some(t) = self.table.as_deref_mut() else {
            return Err(ExecError::NoTable("stage 1 (table-reported attitudes)".into()));
        };
        let inner = if two_axes { Some(t.position_deg(Axis::Inner).await?) } else { None };
        let outer = t.position_deg(Axis::Outer).await?;
        for (ax, read, asked) in [(Axis::Inner, inner, spec.inner_deg), (Axis::Outer, Some(outer), spec.outer_deg)] {
            if let Some(r) = read {
                let off = station_drivers::table::client::short_delta(asked, r);
                if off.abs() > 0.01 {
                    return Ok(Some(format!(
                        "the rate table reports axis {ax} at {r:.4} deg, {off:+.4} deg from the commanded {asked} deg"
                    )));
                }
            }
        }
        let c = crate::stage1::table_attitude(&c0, inner.unwrap_or(spec.inner_deg), outer);
        self.activity = format!("{label}: dwell {dwell_s:.0} s (waiting for still)");
        self.publish_progress(true);
        self.catch_up().await?;
        // A unit that does not come to rest here is a bad position too.
        match self.wait_still().await {
            Ok(()) => {}
            Err(ExecError::Motion { reason, .. }) => return Ok(Some(reason)),
            Err(e) => return Err(e),
        }
        let t0 = self.imu.borrow().t_s;
        let rows = [0, 1, 2].map(|r| [0, 1, 2].map(|k| c[(r, k)]));
        let pos = Stage1Position {
            label: label.to_string(),
            t_start_s: t0,
            t_end_s: t0 + dwell_s,
            c_b_n: rows,
            inner_deg: inner,
            outer_deg: Some(outer),
        };
        shared.lock().unwrap_or_else(|e| e.into_inner()).pending.push(pos);
        self.activity = format!("{label}: dwell {dwell_s:.0} s");
        self.publish_progress(true);
        match self.wait_imu_time(dwell_s).await {
            Ok(()) => {}
            Err(ExecError::Imu(why)) if !why.starts_with("no IMU") => return Ok(Some(why)),
            Err(e) => return Err(e),
        }
        // The table held still and in position all along?
        if let Some(t) = self.table.as_deref_mut() {
            let axes: &[Axis] = if two_axes { &[Axis::Inner, Axis::Outer] } else { &[Axis::Outer] };
            for &ax in axes {
                let st = t.status(ax).await?;
                if st.fault {
                    t.safe_stop().await;
                    return Ok(Some(format!("rate table axis {ax} latched a fault during the dwell")));
                }
                if !st.in_position {
                    return Ok(Some(format!("rate table axis {ax} left its position during the dwell")));
                }
            }
        }
        // The data's verdict, once the engine has the whole dwell.
        loop {
            if let Some(v) = shared.lock().unwrap_or_else(|e| e.into_inner()).verdicts.get(label) {
                return Ok(v.clone());
            }
            self.next_state().await?;
        }
    }
}
