//! What a calibration asks of a rate table.

use std::time::Duration;

use tokio::time::Instant;

use tokio_util::sync::CancellationToken;

use super::axis::{Axis, AxisSel, AxisStatus, Interlock, Mode};
use super::dialect::{Command, Dialect, Reply};
use super::error::TableError;
use super::transport::LineTransport;

/// Limits and timing of the client.
#[derive(Debug, Clone)]
pub struct ClientOptions {
    pub rate_limit_deg_s: f64,
    pub accel_limit_deg_s2: f64,
    /// Added to a move's profiled time before it is declared stuck.
    pub move_timeout_margin_s: f64,
    /// How often `:STAT?` / `:READ:POS?` are polled during motion.
    pub poll_interval: Duration,
}

impl Default for ClientOptions {
    fn default() -> Self {
        Self {
            rate_limit_deg_s: 50.0,
            accel_limit_deg_s2: 20.0,
            move_timeout_margin_s: 20.0,
            poll_interval: Duration::from_millis(10),
        }
    }
}

/// How a completed motion went, from the table's own readings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MoveReport {
    /// Position read after the motion, 0 <= deg < 360.
    pub final_deg: f64,
    /// Angle turned as the table measured it (unwrapped, signed).
    pub turned_deg: f64,
    pub wall_s: f64,
}

/// A connected, identified table. Drop it only after [`TableClient::shutdown`].
pub struct TableClient {
    link: Box<dyn LineTransport>,
    dialect: Box<dyn Dialect>,
    opts: ClientOptions,
    ident: String,
}

/// Wrap to [0, 360).
pub fn wrap_360(deg: f64) -> f64 {
    let w = deg.rem_euclid(360.0);
    if w >= 360.0 {
        0.0
    } else {
        w
    }
}

/// Shortest signed difference `to - from`, in (-180, 180].
pub fn short_delta(from: f64, to: f64) -> f64 {
    let d = (to - from).rem_euclid(360.0);
    if d > 180.0 {
        d - 360.0
    } else {
        d
    }
}

/// Time of a trapezoidal (or triangular) profile over `dist_deg`.
pub fn profile_time_s(dist_deg: f64, rate_deg_s: f64, accel_deg_s2: f64) -> f64 {
    let d = dist_deg.abs();
    let (v, a) = (rate_deg_s.abs().max(1e-6), accel_deg_s2.abs().max(1e-6));
    if d >= v * v / a {
        d / v + v / a
    } else {
        2.0 * (d / a).sqrt()
    }
}

impl TableClient {
    /// Identify the controller (`*IDN?`).
    pub async fn connect(
        link: Box<dyn LineTransport>,
        dialect: Box<dyn Dialect>,
        opts: ClientOptions,
    ) -> Result<Self, TableError> {
        let mut c = Self { link, dialect, opts, ident: String::new() };
        match c.request(&Command::Identify).await? {
            Reply::Ident(id) => c.ident = id,
            other => return Err(TableError::BadReply { command: "*IDN?".into(), reply: format!("{other:?}") }),
        }
        tracing::info!(table = %c.ident, link = %c.link.describe(), dialect = c.dialect.name(), "rate table identified");
        Ok(c)
    }

    /// `<vendor>,<model>,<serial>,<firmware>`.
    pub fn ident(&self) -> &str {
        &self.ident
    }

    pub fn options(&self) -> &ClientOptions {
        &self.opts
    }

    async fn request(&mut self, cmd: &Command) -> Result<Reply, TableError> {
        let line = self.dialect.encode(cmd);
        tracing::trace!(%line, "table <-");
        let reply = self.link.exchange(&line).await?;
        tracing::trace!(%reply, "table ->");
        self.dialect.decode(cmd, &reply)
    }

    async fn ok(&mut self, cmd: Command) -> Result<(), TableError> {
        self.request(&cmd).await.map(|_| ())
    }

    pub async fn status(&mut self, axis: Axis) -> Result<AxisStatus, TableError> {
        match self.request(&Command::Status(axis)).await? {
            Reply::Status(s) => Ok(s),
            other => Err(self.unexpected(&Command::Status(axis), other)),
        }
    }

    pub async fn position_deg(&mut self, axis: Axis) -> Result<f64, TableError> {
        match self.request(&Command::ReadPosition(axis)).await? {
            Reply::Degrees(d) => Ok(d),
            other => Err(self.unexpected(&Command::ReadPosition(axis), other)),
        }
    }

    pub async fn rate_deg_s(&mut self, axis: Axis) -> Result<f64, TableError> {
        match self.request(&Command::ReadRate(axis)).await? {
            Reply::DegreesPerSecond(d) => Ok(d),
            other => Err(self.unexpected(&Command::ReadRate(axis), other)),
        }
    }

    pub async fn interlock(&mut self, axis: Axis) -> Result<Interlock, TableError> {
        match self.request(&Command::InterlockQuery(axis)).await? {
            Reply::Interlock(i) => Ok(i),
            other => Err(self.unexpected(&Command::InterlockQuery(axis), other)),
        }
    }

    fn unexpected(&self, cmd: &Command, reply: Reply) -> TableError {
        TableError::BadReply { command: self.dialect.encode(cmd), reply: format!("{reply:?}") }
    }

    /// Ready the axes for a run: clear a latched fault, close the
    /// interlock, set the limits, position mode.
    pub async fn prepare(&mut self, axes: &[Axis]) -> Result<(), TableError> {
        let r = self.prepare_inner(axes).await;
        self.stopped_on_error(r).await
    }

    async fn prepare_inner(&mut self, axes: &[Axis]) -> Result<(), TableError> {
        for &axis in axes {
            if self.interlock(axis).await? == Interlock::Fault {
                tracing::warn!(%axis, "table axis has a latched fault; resetting the interlock");
                self.ok(Command::InterlockReset(axis.into())).await?;
                if self.interlock(axis).await? == Interlock::Fault {
                    return Err(TableError::InterlockFault { axis });
                }
            }
            self.ok(Command::InterlockClose(axis.into())).await?;
            self.ok(Command::SetMode(axis.into(), Mode::Position)).await?;
            self.ok(Command::RateLimit(axis, self.opts.rate_limit_deg_s)).await?;
            self.ok(Command::AccelLimit(axis, self.opts.accel_limit_deg_s2)).await?;
        }
        Ok(())
    }

    /// The safe stop: `:MODE:OFF ALL`, best effort (the link may be gone).
    pub async fn safe_stop(&mut self) {
        match self.ok(Command::SetMode(AxisSel::All, Mode::Off)).await {
            Ok(()) => tracing::warn!("rate table stopped (:MODE:OFF ALL)"),
            Err(e) => tracing::error!("could not stop the rate table (:MODE:OFF ALL): {e}"),
        }
    }

    /// `r` as it is, after the safe stop when it is an error: how every
    /// command sequence that moves (or readies) the table ends.
    async fn stopped_on_error<T>(&mut self, r: Result<T, TableError>) -> Result<T, TableError> {
        if r.is_err() {
            self.safe_stop().await;
        }
        r
    }

    /// End of a run (or a re-mount): all axes off, interlocks open.
    pub async fn shutdown(&mut self) {
        match self.ok(Command::SetMode(AxisSel::All, Mode::Off)).await {
            Ok(()) => tracing::info!("rate table off (:MODE:OFF ALL)"),
            Err(e) => tracing::error!("could not stop the rate table (:MODE:OFF ALL): {e}"),
        }
        if let Err(e) = self.ok(Command::InterlockOpen(AxisSel::All)).await {
            tracing::warn!("could not open the table interlocks: {e}");
        }
    }

    /// Move `axis` to absolute `deg` the short way, profiled at `rate_deg_s`
    /// (capped by the rate limit). Stops the table on any error.
    pub async fn move_to(
        &mut self,
        axis: Axis,
        deg: f64,
        rate_deg_s: f64,
        cancel: &CancellationToken,
    ) -> Result<MoveReport, TableError> {
        let r = self.move_to_inner(axis, deg, rate_deg_s, cancel).await;
        self.stopped_on_error(r).await
    }

    async fn move_to_inner(
        &mut self,
        axis: Axis,
        deg: f64,
        rate_deg_s: f64,
        cancel: &CancellationToken,
    ) -> Result<MoveReport, TableError> {
        let start = Instant::now();
        let from = self.position_deg(axis).await?;
        let target = wrap_360(deg);
        let delta = short_delta(from, target);
        let rate = rate_deg_s.abs().min(self.opts.rate_limit_deg_s);
        self.ok(Command::SetMode(axis.into(), Mode::Position)).await?;
        self.ok(Command::RateLimit(axis, rate)).await?;
        self.ok(Command::DemandPosition(axis, target)).await?;
        let budget = profile_time_s(delta, rate, self.opts.accel_limit_deg_s2) + self.opts.move_timeout_margin_s;
        let during = format!("move to {target:.3} deg");
        let mut last = from;
        let mut turned = 0.0;
        loop {
            let st = self.status(axis).await?;
            if st.fault {
                return Err(TableError::Fault { axis, status: st, during });
            }
            let pos = self.position_deg(axis).await?;
            turned += short_delta(last, pos);
            last = pos;
            if st.move_done() {
                return Ok(MoveReport { final_deg: pos, turned_deg: turned, wall_s: start.elapsed().as_secs_f64() });
            }
            Self::pause(self.opts.poll_interval, axis, &during, start, budget, cancel).await?;
        }
    }

    async fn pause(
        poll: Duration,
        axis: Axis,
        during: &str,
        start: Instant,
        budget_s: f64,
        cancel: &CancellationToken,
    ) -> Result<(), TableError> {
        if start.elapsed().as_secs_f64() > budget_s {
            return Err(TableError::Timeout { axis, during: during.to_string(), after_s: budget_s });
        }
        tokio::select! {
            _ = cancel.cancelled() => Err(TableError::Aborted { reason: format!("cancelled during {during}") }),
            _ = tokio::time::sleep(poll) => Ok(()),
        }
    }

    /// Turn `axis` by a signed `deg` at `rate_deg_s`. Under 180 deg a
    /// profiled position move; otherwise rate mode: ramp up, run, ramp down
    /// where the remaining angle equals the ramp, then a final position move
    /// to the exact target. Stops the table on any error.
    pub async fn turn(
        &mut self,
        axis: Axis,
        deg: f64,
        rate_deg_s: f64,
        cancel: &CancellationToken,
    ) -> Result<MoveReport, TableError> {
        let r = self.turn_inner(axis, deg, rate_deg_s, cancel).await;
        self.stopped_on_error(r).await
    }

    async fn turn_inner(
        &mut self,
        axis: Axis,
        deg: f64,
        rate_deg_s: f64,
        cancel: &CancellationToken,
    ) -> Result<MoveReport, TableError> {
        let start = Instant::now();
        let from = self.position_deg(axis).await?;
        let target = wrap_360(from + deg);
        // A profiled move goes the short way: only unambiguous below 180 deg.
        if deg.abs() < 179.0 {
            let mut rep = self.move_to_inner(axis, target, rate_deg_s, cancel).await?;
            rep.wall_s = start.elapsed().as_secs_f64();
            return Ok(rep);
        }
        let rate = rate_deg_s.abs().min(self.opts.rate_limit_deg_s);
        let accel = self.opts.accel_limit_deg_s2;
        let signed_rate = rate * deg.signum();
        let ramp_deg = rate * rate / (2.0 * accel);
        let budget = profile_time_s(deg, rate, accel) + 2.0 * self.opts.move_timeout_margin_s;
        let during = format!("turn of {deg:.1} deg at {rate:.2} deg/s");
        self.ok(Command::SetMode(axis.into(), Mode::Rate)).await?;
        self.ok(Command::DemandRate(axis, signed_rate)).await?;
        let mut unwrap = Unwrapper::new(from, deg.signum());
        // Run until the ramp-down distance is left.
        loop {
            Self::pause(self.opts.poll_interval, axis, &during, start, budget, cancel).await?;
            let st = self.status(axis).await?;
            if st.fault {
                return Err(TableError::Fault { axis, status: st, during });
            }
            let pos = self.position_deg(axis).await?;
            if unwrap.push(pos).abs() >= deg.abs() - ramp_deg {
                break;
            }
        }
        self.ok(Command::DemandRate(axis, 0.0)).await?;
        // Wait for the ramp down before switching modes.
        loop {
            Self::pause(self.opts.poll_interval, axis, &during, start, budget, cancel).await?;
            let st = self.status(axis).await?;
            if st.fault {
                return Err(TableError::Fault { axis, status: st, during });
            }
            unwrap.push(self.position_deg(axis).await?);
            if self.rate_deg_s(axis).await?.abs() < (0.002 * rate).max(0.01) {
                break;
            }
        }
        // The residual is a few degrees at most: the short way is the right way.
        self.ok(Command::SetMode(axis.into(), Mode::Position)).await?;
        self.ok(Command::RateLimit(axis, rate)).await?;
        self.ok(Command::DemandPosition(axis, target)).await?;
        let (mut last, mut turned) = (unwrap.last_deg, unwrap.turned_deg);
        loop {
            let st = self.status(axis).await?;
            if st.fault {
                return Err(TableError::Fault { axis, status: st, during });
            }
            let pos = self.position_deg(axis).await?;
            turned += short_delta(last, pos);
            last = pos;
            if st.move_done() {
                return Ok(MoveReport { final_deg: pos, turned_deg: turned, wall_s: start.elapsed().as_secs_f64() });
            }
            Self::pause(self.opts.poll_interval, axis, &during, start, budget, cancel).await?;
        }
    }
}

/// Counts the angle of a one-way turn from wrapped position readings, each
/// step taken in the direction of the turn. It needs a reading at least
/// every half revolution: a real table at 50 deg/s read every 5 ms turns
/// 0.25 deg between two, and the simulator waits for the host's reads
/// (at most 60 deg between two). An earlier version guessed whole
/// revolutions from the wall-clock rate when a poll came late; on a loaded
/// machine the simulated world had waited for its reader too (pty
/// back-pressure), and the guess added a revolution that never happened: a
/// 180-deg turn ran 540 deg, a 1620-deg turn 1980 deg. A revolution lost to
/// a host that stalls for half a revolution's time on a real table is
/// caught by the executor, which measures every turn from the gyro data.
struct Unwrapper {
    dir: f64,
    last_deg: f64,
    turned_deg: f64,
}

impl Unwrapper {
    fn new(from_deg: f64, dir: f64) -> Self {
        Self { dir: if dir < 0.0 { -1.0 } else { 1.0 }, last_deg: from_deg, turned_deg: 0.0 }
    }

    /// The angle turned so far (signed), given the latest position.
    fn push(&mut self, pos_deg: f64) -> f64 {
        // The forward step modulo a revolution; a reading a hair behind is a standstill.
        let mut fwd = (self.dir * (pos_deg - self.last_deg)).rem_euclid(360.0);
        if fwd > 359.0 {
            fwd -= 360.0;
        }
        self.turned_deg += self.dir * fwd;
        self.last_deg = pos_deg;
        self.turned_deg
    }
}

#[cfg(test)]
mod tests {
    use std::sync::{Arc, Mutex};

    use super::super::{Acutrol, MockLink};
    use super::*;

    /// Readings up to 60 deg apart either way, with a reading a hair
    /// behind (a table settling): counted to the reading, never a
    /// revolution off.
    #[test]
    fn unwrapper_counts_readings_up_to_60_deg_apart() {
        for dir in [1.0, -1.0] {
            let mut u = Unwrapper::new(10.0, dir);
            let mut truth: f64 = 10.0;
            for i in 0..200u32 {
                truth += dir * f64::from((i * 7919) % 61);
                if i % 17 == 16 {
                    truth -= dir * 0.3;
                }
                let got = u.push(truth.rem_euclid(360.0));
                assert!(
                    (got - (truth - 10.0)).abs() < 1e-6,
                    "dir {dir} reading {i}: counted {got}, turned {}",
                    truth - 10.0
                );
            }
            assert!(u.turned_deg.abs() > 10.0 * 360.0);
        }
    }

    /// A tiny table: every command advances time by `dt`; position moves
    /// profiled at the rate limit (no accel model), rate mode at the demand.
    #[derive(Default)]
    struct Fake {
        pos: [f64; 2],
        rate: [f64; 2],
        target: [Option<f64>; 2],
        rate_mode: [bool; 2],
        limit: [f64; 2],
        fault_after_steps: Option<usize>,
        stuck: bool,
        steps: usize,
        fault: bool,
    }

    impl Fake {
        fn step(&mut self) {
            let dt = 0.05;
            self.steps += 1;
            if self.fault_after_steps.is_some_and(|n| self.steps >= n) {
                self.fault = true;
            }
            if self.fault || self.stuck {
                return;
            }
            for i in 0..2 {
                if self.rate_mode[i] {
                    self.pos[i] = wrap_360(self.pos[i] + self.rate[i] * dt);
                } else if let Some(t) = self.target[i] {
                    let d = short_delta(self.pos[i], t);
                    let max = self.limit[i].max(1.0) * dt;
                    self.pos[i] = wrap_360(self.pos[i] + d.clamp(-max, max));
                    if d.abs() <= max {
                        self.pos[i] = t;
                        self.target[i] = None;
                    }
                }
            }
        }

        fn handle(&mut self, line: &str) -> String {
            self.step();
            let ax = |s: &str| -> usize {
                if s.trim().starts_with('1') {
                    0
                } else {
                    1
                }
            };
            let (head, arg) = line.split_once(' ').unwrap_or((line, ""));
            let nums: Vec<&str> = arg.split(',').collect();
            match head {
                "*IDN?" => "OK Fake,T2,001,1.0".into(),
                ":STAT?" => {
                    let i = ax(arg);
                    let done = self.target[i].is_none() && !self.rate_mode[i];
                    let bits = 1 | if done { 6 } else { 8 } | if self.fault { 16 } else { 0 };
                    format!("OK {bits}")
                }
                ":READ:POS?" => format!("OK {}", self.pos[ax(arg)]),
                ":READ:RATE?" => {
                    let i = ax(arg);
                    format!("OK {}", if self.rate_mode[i] { self.rate[i] } else { 0.0 })
                }
                ":INTERLOCK?" => "OK Closed".into(),
                ":MODE:RATE" => {
                    self.rate_mode[ax(arg)] = true;
                    "OK".into()
                }
                ":MODE:POS" => {
                    self.rate_mode[ax(arg)] = false;
                    "OK".into()
                }
                ":DEM:POS" => {
                    self.target[ax(nums[0])] = Some(nums[1].parse().unwrap());
                    "OK".into()
                }
                ":DEM:RATE" => {
                    self.rate[ax(nums[0])] = nums[1].parse().unwrap();
                    "OK".into()
                }
                ":LIM:RATE" => {
                    self.limit[ax(nums[1])] = nums[2].parse().unwrap();
                    "OK".into()
                }
                _ => "OK".into(),
            }
        }
    }

    async fn client(fake: Fake) -> (TableClient, Arc<Mutex<Vec<String>>>) {
        let fake = Arc::new(Mutex::new(fake));
        let link = MockLink::new(move |l| Some(fake.lock().unwrap().handle(l)));
        let log = link.log();
        let opts =
            ClientOptions { poll_interval: Duration::from_millis(1), move_timeout_margin_s: 2.0, ..Default::default() };
        let c = TableClient::connect(Box::new(link), Box::new(Acutrol), opts).await.unwrap();
        (c, log)
    }

    fn saw_stop(log: &Arc<Mutex<Vec<String>>>) -> bool {
        log.lock().unwrap().iter().any(|l| l == ":MODE:OFF ALL")
    }

    #[test]
    fn geometry_helpers() {
        assert_eq!(short_delta(350.0, 10.0), 20.0);
        assert_eq!(short_delta(10.0, 350.0), -20.0);
        assert_eq!(wrap_360(-90.0), 270.0);
        assert!((profile_time_s(90.0, 20.0, 20.0) - 5.5).abs() < 1e-12);
        assert!((profile_time_s(5.0, 20.0, 20.0) - 1.0).abs() < 1e-12);
    }

    #[tokio::test]
    async fn profiled_move_goes_the_short_way() {
        let (mut c, _) = client(Fake { pos: [0.0, 350.0], ..Default::default() }).await;
        c.prepare(&[Axis::Outer]).await.unwrap();
        let rep = c.move_to(Axis::Outer, 20.0, 20.0, &CancellationToken::new()).await.unwrap();
        assert_eq!(rep.final_deg, 20.0);
        assert!((rep.turned_deg - 30.0).abs() < 1e-9, "{rep:?}");
    }

    #[tokio::test]
    async fn full_turns_use_rate_mode_and_end_on_target() {
        let (mut c, log) = client(Fake { pos: [0.0, 10.0], ..Default::default() }).await;
        let rep = c.turn(Axis::Outer, -720.0, 20.0, &CancellationToken::new()).await.unwrap();
        assert_eq!(rep.final_deg, 10.0);
        assert!((rep.turned_deg + 720.0).abs() < 1e-6, "{rep:?}");
        let log = log.lock().unwrap();
        assert!(log.iter().any(|l| l == ":MODE:RATE 2"));
        assert!(log.iter().any(|l| l == ":DEM:RATE 2,-20.000000"));
        assert_eq!(log.iter().rfind(|l| l.starts_with(":DEM:POS")).unwrap(), ":DEM:POS 2,10.000000");
    }

    #[tokio::test]
    async fn a_fault_mid_move_stops_the_table() {
        let (mut c, log) = client(Fake { fault_after_steps: Some(12), ..Default::default() }).await;
        let err = c.move_to(Axis::Inner, 90.0, 20.0, &CancellationToken::new()).await.unwrap_err();
        assert!(matches!(err, TableError::Fault { axis: Axis::Inner, .. }), "{err}");
        assert!(saw_stop(&log));
    }

    #[tokio::test]
    async fn a_stuck_move_times_out_and_stops() {
        let (mut c, log) = client(Fake { stuck: true, ..Default::default() }).await;
        c.opts.move_timeout_margin_s = 0.2;
        let err = c.move_to(Axis::Outer, 5.0, 20.0, &CancellationToken::new()).await.unwrap_err();
        match err {
            TableError::Timeout { after_s, .. } => assert!((after_s - (1.0 + 0.2)).abs() < 1e-9),
            e => panic!("{e}"),
        }
        assert!(saw_stop(&log));
    }

    #[tokio::test]
    async fn cancel_and_lost_link_stop_the_table() {
        let (mut c, log) = client(Fake { stuck: true, ..Default::default() }).await;
        let cancel = CancellationToken::new();
        cancel.cancel();
        let err = c.turn(Axis::Outer, 360.0, 20.0, &cancel).await.unwrap_err();
        assert!(matches!(err, TableError::Aborted { .. }), "{err}");
        assert!(saw_stop(&log));

        let mut n = 0;
        let link = MockLink::new(move |_| {
            n += 1;
            (n < 4).then(|| "OK 0".to_string())
        });
        let log = link.log();
        let mut c = TableClient::connect(Box::new(link), Box::new(Acutrol), ClientOptions::default()).await.unwrap();
        let err = c.move_to(Axis::Outer, 90.0, 20.0, &CancellationToken::new()).await.unwrap_err();
        assert!(err.is_link_error(), "{err}");
        assert!(saw_stop(&log), "the stop is attempted even on a dead link");
    }
}
