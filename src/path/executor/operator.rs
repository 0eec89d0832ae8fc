//! The executor through an operator: prompted turns and re-mounts, each
//! checked from the data after the move.

use super::*;

impl Executor<'_> {
    pub(super) async fn operator_turn(&mut self, deg: f64, rate_deg_s: f64) -> Result<(), ExecError> {
        let axis_b = self.body_axis(TurnAxis::Vertical);
        let tol = 10.0 + 0.05 * deg.abs();
        let mut asked = deg;
        let mut total_measured = 0.0;
        let mut attempts = 0;
        loop {
            attempts += 1;
            let dir = if asked >= 0.0 { "counter-clockwise" } else { "clockwise" };
            let secs = asked.abs() / rate_deg_s.abs().max(1e-6);
            let text = format!(
                "step {}: turn the unit {:.0} deg {dir} (seen from above) about the vertical, at about {rate_deg_s:.0} deg/s ({secs:.0} s), then hold it still and confirm",
                self.step + 1,
                asked.abs()
            );
            self.activity = format!("operator: turn {asked:+.0} deg about the vertical");
            let before = self.imu.borrow().clone();
            let op = Op::Turn { axis: TurnAxis::Vertical, deg: asked, rate_deg_s };
            self.prompt(text, &op, None, Some(asked), Some(rate_deg_s)).await?;
            self.catch_up().await?;
            self.wait_still().await?;
            let after = self.imu.borrow().clone();
            let measured = axis_b.and_then(|a| self.measured_deg(&before, &after, &a));
            self.report.turns.push(TurnCheck {
                step: self.step,
                axis: TurnAxis::Vertical,
                asked_deg: asked,
                measured_deg: measured,
                attempts,
            });
            let Some(m) = measured else { return Ok(()) };
            total_measured += m;
            let missing = deg - total_measured;
            if missing.abs() <= tol {
                return Ok(());
            }
            if attempts >= 2 {
                return Err(ExecError::Motion {
                    step: self.step + 1,
                    reason: format!("asked for a turn of {deg:+.0} deg about the vertical, the IMU measured {total_measured:+.0} deg, also after one correction"),
                });
            }
            self.hub.publish(Message::warning(format!(
                "step {}: the turn measured {m:+.0} deg, asked {deg:+.0} deg: turn {missing:+.0} deg more",
                self.step + 1
            )));
            asked = missing;
        }
    }

    pub(super) async fn reorient(
        &mut self,
        up: BodyAxis,
        inner_axis: Option<BodyAxis>,
        mark_axis: Option<BodyAxis>,
    ) -> Result<(), ExecError> {
        // Mixed mode: the table goes to its mount position, then servo off
        // and interlocks open before anyone touches it.
        let on_table = self.table.is_some();
        if on_table {
            self.activity = "table: to the mount position for a re-mount".into();
            self.publish_progress(true);
            let cancel = self.cancel.clone();
            let axes = self.table_axes();
            let rate = self.cfg.table.rate_limit_deg_s.min(20.0);
            for &ax in axes {
                let t = self.table.as_deref_mut().ok_or_else(|| ExecError::NoTable("re-mount".into()))?;
                t.move_to(ax, 0.0, rate, &cancel).await.map_err(|e| self.table_error(e))?;
            }
            if let Some(t) = self.table.as_deref_mut() {
                t.shutdown().await;
            }
        }
        let r = self.reorient_prompted(up, inner_axis, mark_axis, on_table).await;
        if on_table {
            let axes = self.table_axes();
            if let Some(t) = self.table.as_deref_mut() {
                if r.is_ok() {
                    t.prepare(axes).await?;
                }
            }
        }
        r
    }

    pub(super) async fn reorient_prompted(
        &mut self,
        up: BodyAxis,
        inner_axis: Option<BodyAxis>,
        mark_axis: Option<BodyAxis>,
        on_table: bool,
    ) -> Result<(), ExecError> {
        for attempt in 1..=2 {
            let text = if on_table {
                let along =
                    inner_axis.map(|a| format!(" and its {} axis along the inner axis", a.name())).unwrap_or_default();
                format!(
                    "step {}: the table is off at its mount position: re-mount the unit with its {} face up{along}, stand clear, then confirm",
                    self.step + 1,
                    up.name()
                )
            } else {
                let mark = mark_axis
                    .map(|a| format!(" and its {} axis pointing at the base's reference mark", a.name()))
                    .unwrap_or_default();
                format!(
                    "step {}: put the unit on the leveled base with its {} face up{mark}, then hold it still and confirm",
                    self.step + 1,
                    up.name()
                )
            };
            self.activity = format!("operator: {} face up", up.name());
            self.prompt(text, &Op::Reorient { up, inner_axis, mark_axis }, Some(up.name().to_string()), None, None)
                .await?;
            self.catch_up().await?;
            self.wait_still().await?;
            // Check the face from gravity over a short still window.
            let a = self.imu.borrow().clone();
            self.wait_imu_time(1.0).await?;
            let b = self.imu.borrow().clone();
            let Some(f) = self.mean_force(&a, &b) else { return Ok(()) };
            let want = Vector3::from(up.vector());
            let angle_deg = f.angle(&want).to_degrees();
            if angle_deg < 20.0 {
                return Ok(());
            }
            let why = format!("the unit is not {} up: its up direction is {angle_deg:.0} deg away from it", up.name());
            if attempt == 2 {
                return Err(ExecError::Motion { step: self.step + 1, reason: why });
            }
            self.hub.publish(Message::warning(format!("step {}: {why}; try again", self.step + 1)));
        }
        Ok(())
    }

    pub(super) async fn prompt(
        &mut self,
        text: String,
        op: &Op,
        up: Option<String>,
        turn_deg: Option<f64>,
        rate_deg_s: Option<f64>,
    ) -> Result<(), ExecError> {
        let id = self.hub.next_prompt_id();
        let prompt = Prompt { run: self.run_id, id, step: self.step, text, confirm: true, up, turn_deg, rate_deg_s };
        self.publish_progress(true);
        if let Some(h) = self.hands {
            h.perform(op);
        }
        let t_prompt = self.imu.borrow().t_s;
        let hub = self.hub.clone();
        hub.prompt_and_wait(prompt, &self.cancel).await.ok_or(ExecError::Aborted)?;
        // A confirm may come before the motion is over (or even began, from a
        // script): the step is done once the unit moved and is still again.
        self.wait_moved_since(t_prompt).await
    }

    pub(super) async fn wait_moved_since(&mut self, t_prompt: f64) -> Result<(), ExecError> {
        let t0 = self.imu.borrow().t_s;
        let limit = self.cfg.control.stillness_timeout_s;
        loop {
            let s = self.imu.borrow().clone();
            if s.last_motion_t_s >= t_prompt {
                return Ok(());
            }
            if s.t_s - t0 > limit {
                tracing::warn!(step = self.step, "confirmed, but no motion was seen since the prompt");
                return Ok(()); // the motion check says what is wrong
            }
            self.next_state().await?;
        }
    }
}
