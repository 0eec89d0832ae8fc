//! The executor on the rate table: commanded turns, checked from the data.

use super::*;

impl Executor<'_> {
    pub(super) fn table_error(&self, e: TableError) -> ExecError {
        if matches!(e, TableError::Aborted { .. }) && self.cancel.is_cancelled() {
            ExecError::Aborted
        } else {
            ExecError::Table(e)
        }
    }

    pub(super) fn table_axis(&self, axis: TurnAxis, op: &Op) -> Result<Axis, ExecError> {
        if self.table.is_none() {
            return Err(ExecError::NoTable(format!("{op:?}")));
        }
        Ok(match axis {
            TurnAxis::Inner => Axis::Inner,
            TurnAxis::Outer | TurnAxis::Vertical => Axis::Outer,
        })
    }

    pub(super) async fn table_turn(&mut self, axis: TurnAxis, deg: f64, rate_deg_s: f64) -> Result<(), ExecError> {
        let op = Op::Turn { axis, deg, rate_deg_s };
        let ax = self.table_axis(axis, &op)?;
        let axis_b = self.body_axis(axis);
        let tol = 1.0 + 0.01 * deg.abs();
        let mut attempts = 0;
        loop {
            attempts += 1;
            self.activity = format!("table: turn {} {deg:+.0} deg at {rate_deg_s:.0} deg/s", axis_name(axis));
            self.publish_progress(true);
            let before = self.imu.borrow().clone();
            let cancel = self.cancel.clone();
            let t = self.table.as_deref_mut().ok_or_else(|| ExecError::NoTable(format!("{op:?}")))?;
            t.turn(ax, deg, rate_deg_s, &cancel).await.map_err(|e| self.table_error(e))?;
            // The angle counts once the unit is at rest again, as judged on
            // data from after the move: an engine that lags the table (a
            // loaded machine) would otherwise still say "still" from before
            // the turn, and the turn would be measured short.
            self.catch_up().await?;
            self.wait_still().await?;
            let after = self.imu.borrow().clone();
            let measured = axis_b.and_then(|a| self.measured_deg(&before, &after, &a));
            self.report.turns.push(TurnCheck {
                step: self.step,
                axis,
                asked_deg: deg,
                measured_deg: measured,
                attempts,
            });
            match measured {
                // The inner axis may lie along another body axis after a re-mount: its sign is not checked.
                Some(m)
                    if (if axis == TurnAxis::Inner { (m.abs() - deg.abs()).abs() } else { (m - deg).abs() }) > tol =>
                {
                    let why = format!(
                        "the {} turn of {deg:+.1} deg measured {m:+.1} deg about the axis in the IMU data",
                        axis_name(axis)
                    );
                    if attempts >= 2 {
                        if let Some(t) = self.table.as_deref_mut() {
                            t.safe_stop().await;
                        }
                        return Err(ExecError::Motion {
                            step: self.step + 1,
                            reason: format!(
                                "{why}, twice; check the mounting (is the unit slipping?) and table.inner_axis_body"
                            ),
                        });
                    }
                    tracing::warn!("{why}: repeating the turn once");
                    self.hub.publish(Message::warning(format!("step {}: {why}; repeating the turn", self.step + 1)));
                }
                None => {
                    tracing::warn!(
                        step = self.step,
                        "turn not checked against the IMU data (data gap or no level reference)"
                    );
                    return Ok(());
                }
                _ => return Ok(()),
            }
        }
    }

    pub(super) fn table_axes(&self) -> &'static [Axis] {
        if self.cfg.table.axes >= 2 {
            &[Axis::Inner, Axis::Outer]
        } else {
            &[Axis::Outer]
        }
    }
}
