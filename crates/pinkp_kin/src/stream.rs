//! The run-time loop's state (docs/design.md §5, "Inference"): the IMU window and the joint-state
//! buffer, and one step of predict -> refine the first step -> push it into the buffer.
//!
//! [`Stream`] is what `pinkp.runtime.Stream` drives one frame at a time; [`closed_loop`] runs
//! many recorded sequences through the same code in parallel (the closed-loop evaluation), so
//! both give the same numbers by construction.
//!
//! Windows are stored oldest first and shifted by one frame per step (a few hundred numbers,
//! cheaper than ring-buffer index arithmetic in the network's input loop). An empty IMU window
//! is filled with the first frame it gets (the network sees a still history), and gaps in the
//! input are bridged with the stream's own predictions ([`Stream::bridge`]).

use rayon::prelude::*;

use nalgebra::Matrix3;

use crate::batch::{check_finite, expect_len};
use crate::error::{KinError, Result};
use crate::model::Model;
use crate::network::{Network, Workspace};
use crate::pose::{rotation_angle, Pose};
use crate::refine::{LinkMeasurement, RefineOptions, RefineStatus, Refiner};

/// What the refinement of a step is measured against: the base state and the refinement
/// frames' measured twists with per-component weights, and optionally their rotations with
/// per-frame weights (see [`Refiner::refine`]).
#[derive(Debug, Clone, Copy)]
pub struct Measurement<'a> {
    pub base_pose: Pose,
    pub base_twist: &'a [f64],
    pub links: LinkMeasurement<'a>,
}

/// What a stream pushes into its joint-state buffer after each step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BufferSource {
    /// The prediction's first step, refined when a refiner exists and something was
    /// measured: PINKP's loop.
    Prediction,
    /// Closed-loop inverse kinematics (the paper's CLIK buffer): the last buffered state
    /// moved on by its velocity over `dt` seconds, then refined against the step's
    /// measurement; the network's prediction is returned as it is and never fed back.
    Clik { dt: f64 },
}

/// Holds groups of joints still while their IMUs say the person is still: where every sensor
/// of a part turned slower than `angular_rate` (rad/s, from consecutive orientations of the IMU
/// window) and accelerated less than `acceleration` (m/s², free acceleration) over the whole
/// window, the part's joints keep the first step's position for all K steps at zero velocity
/// (the buffer takes that zero velocity too). A network predicts motion from postures and from
/// its own buffer; an IMU window without motion says there is none to predict.
#[derive(Debug, Clone, PartialEq)]
pub struct StillGate {
    /// `(IMU indices, joint indices)` of each part.
    pub parts: Vec<(Vec<usize>, Vec<usize>)>,
    pub angular_rate: f64,
    pub acceleration: f64,
    /// Seconds between IMU frames.
    pub dt: f64,
}

impl StillGate {
    /// Whether the sensors `imus` are still over the window (`acc` window x imus x 3, `ori`
    /// window x imus x 9, oldest first).
    fn still(&self, imus: &[usize], count: usize, acc: &[f64], ori: &[f64]) -> bool {
        let frames = acc.len() / (3 * count);
        let limit = self.angular_rate * self.dt;
        imus.iter().all(|&i| {
            let quiet = (0..frames).all(|t| {
                let a = &acc[3 * (t * count + i)..3 * (t * count + i) + 3];
                a.iter().map(|x| x * x).sum::<f64>() < self.acceleration * self.acceleration
            });
            quiet
                && (1..frames).all(|t| {
                    let r = |t: usize| Matrix3::from_row_slice(&ori[9 * (t * count + i)..][..9]);
                    rotation_angle(&(r(t - 1).transpose() * r(t))) < limit
                })
        })
    }

    /// Which joints the gate holds for each of `windows` IMU windows (`acc` windows x frames x
    /// imus x 3, `ori` windows x frames x imus x 9, oldest frame first): `windows x joints`
    /// flags, the joints of every part whose sensors are still over its window. The gate of
    /// [`Stream`], for predictions made outside a stream (e.g. from a ground-truth buffer).
    pub fn held(
        &self,
        acc: &[f64],
        ori: &[f64],
        windows: usize,
        imus: usize,
        joints: usize,
    ) -> Result<Vec<bool>> {
        self.check(imus, joints)?;
        // At least one frame: an empty window is a shape error, not an empty answer.
        let frames = acc
            .len()
            .checked_div(3 * windows * imus)
            .unwrap_or(0)
            .max(1);
        let detail = |width| format!("{windows} windows x frames x {imus} IMUs x {width}");
        expect_len("acc", acc.len(), windows * frames * imus * 3, detail(3))?;
        expect_len("ori", ori.len(), windows * frames * imus * 9, detail(9))?;
        let mut held = vec![false; windows * joints];
        for w in 0..windows {
            let acc = &acc[w * frames * imus * 3..][..frames * imus * 3];
            let ori = &ori[w * frames * imus * 9..][..frames * imus * 9];
            for (sensors, part) in &self.parts {
                if self.still(sensors, imus, acc, ori) {
                    for &j in part {
                        held[w * joints + j] = true;
                    }
                }
            }
        }
        Ok(held)
    }

    fn check(&self, imus: usize, joints: usize) -> Result<()> {
        let bad = |reason: String| KinError::InvalidValue {
            name: "still gate",
            at: String::new(),
            reason,
        };
        for (value, name) in [
            (self.angular_rate, "angular_rate"),
            (self.acceleration, "acceleration"),
            (self.dt, "dt"),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(bad(format!("{name} must be finite and > 0, got {value}")));
            }
        }
        for (sensors, part) in &self.parts {
            if sensors.is_empty() || sensors.iter().any(|&i| i >= imus) {
                return Err(bad(format!("a part's IMUs must be among the {imus}")));
            }
            if part.iter().any(|&j| j >= joints) {
                return Err(bad(format!("a part's joints must be among the {joints}")));
            }
        }
        Ok(())
    }
}

/// How a step ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepStatus {
    /// The prediction went into the buffer as the network gave it (no refiner, or nothing
    /// measured).
    Predicted,
    /// The refiner ran; its status says whether the first step changed.
    Refined(RefineStatus),
}

/// Window and buffer of one stream, with the network (or predictions from outside, e.g. torch
/// on a GPU) and the optional refiner.
pub struct Stream {
    network: Option<Network>,
    workspace: Option<Workspace>,
    refiner: Option<Refiner>,
    window: usize,
    imus: usize,
    joints: usize,
    horizon: usize,
    acc: Vec<f64>,
    ori: Vec<f64>,
    s_buffer: Vec<f64>,
    sdot_buffer: Vec<f64>,
    imu_frames: usize,
    s: Vec<f64>,
    sdot: Vec<f64>,
    has_prediction: bool,
    ood: f32,
    first_s: Vec<f64>,
    first_sdot: Vec<f64>,
    source: BufferSource,
    still: Option<StillGate>,
}

/// Drops the oldest `width` numbers of a window and appends `frame`.
fn shift_in(window: &mut [f64], frame: &[f64]) {
    let width = frame.len();
    window.copy_within(width.., 0);
    let end = window.len();
    window[end - width..].copy_from_slice(frame);
}

impl Stream {
    /// A stream for windows of `window` IMU frames of `imus` sensors and `window - 1` states of
    /// `joints` joints, predicting `horizon` steps (the network's, when one is given).
    pub fn new(
        network: Option<Network>,
        refiner: Option<Refiner>,
        window: usize,
        imus: usize,
        joints: usize,
        horizon: usize,
    ) -> Result<Stream> {
        if let Some(net) = &network {
            net.validate()?;
            let shape = (net.window, net.imus, net.joints, net.horizon);
            if shape != (window, imus, joints, horizon) {
                return Err(KinError::InvalidValue {
                    name: "network",
                    at: String::new(),
                    reason: format!(
                        "has (window, imus, joints, horizon) {shape:?}, the stream {:?}",
                        (window, imus, joints, horizon)
                    ),
                });
            }
        }
        if window < 2 || horizon == 0 || imus == 0 || joints == 0 {
            return Err(KinError::InvalidValue {
                name: "stream",
                at: String::new(),
                reason: "needs window >= 2 and horizon, imus, joints >= 1".into(),
            });
        }
        Ok(Stream {
            workspace: network.as_ref().map(Network::workspace),
            network,
            refiner,
            window,
            imus,
            joints,
            horizon,
            acc: vec![0.0; window * imus * 3],
            ori: vec![0.0; window * imus * 9],
            s_buffer: vec![0.0; (window - 1) * joints],
            sdot_buffer: vec![0.0; (window - 1) * joints],
            imu_frames: 0,
            s: vec![0.0; horizon * joints],
            sdot: vec![0.0; horizon * joints],
            has_prediction: false,
            ood: 0.0,
            first_s: vec![0.0; joints],
            first_sdot: vec![0.0; joints],
            source: BufferSource::Prediction,
            still: None,
        })
    }

    /// Holds parts of the body still while their IMUs are (see [`StillGate`]); `None`: never.
    pub fn set_still_gate(&mut self, gate: Option<StillGate>) -> Result<()> {
        if let Some(g) = &gate {
            g.check(self.imus, self.joints)?;
        }
        self.still = gate;
        Ok(())
    }

    /// Chooses what the buffer takes after each step ([`BufferSource::Prediction`] unless
    /// set); CLIK needs a refiner and `dt > 0`.
    pub fn set_buffer_source(&mut self, source: BufferSource) -> Result<()> {
        if let BufferSource::Clik { dt } = source {
            let reason = if self.refiner.is_none() {
                "needs a refiner (the measurement it tracks)"
            } else if !(dt.is_finite() && dt > 0.0) {
                "needs a finite dt > 0"
            } else {
                ""
            };
            if !reason.is_empty() {
                return Err(KinError::InvalidValue {
                    name: "buffer source",
                    at: "CLIK".into(),
                    reason: reason.into(),
                });
            }
        }
        self.source = source;
        Ok(())
    }

    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// Empties the IMU window and fills the joint buffer with `s`, `sdot`: one state (n) for
    /// every slot, or a whole history ((window - 1) x n, oldest first).
    pub fn reset(&mut self, s: &[f64], sdot: &[f64]) -> Result<()> {
        let n = self.joints;
        let full = self.s_buffer.len();
        for (name, v) in [("s", s), ("sdot", sdot)] {
            if v.len() != n && v.len() != full {
                return Err(KinError::Shape {
                    name,
                    expected: n,
                    got: v.len(),
                    detail: format!("one state (n) or a history ({} x n)", self.window - 1),
                });
            }
            check_finite(name, v, 0)?;
        }
        for (buffer, v) in [(&mut self.s_buffer, s), (&mut self.sdot_buffer, sdot)] {
            for slot in buffer.chunks_exact_mut(n).enumerate() {
                let (k, slot) = slot;
                let from = if v.len() == n { 0 } else { k * n };
                slot.copy_from_slice(&v[from..from + n]);
            }
        }
        self.imu_frames = 0;
        self.has_prediction = false;
        Ok(())
    }

    /// Appends one IMU frame: `acc` imus x 3, `ori` imus x 9.
    pub fn push_imu(&mut self, acc: &[f64], ori: &[f64]) -> Result<()> {
        expect_len("acc", acc.len(), 3 * self.imus, "imus x 3")?;
        expect_len("ori", ori.len(), 9 * self.imus, "imus x 9")?;
        check_finite("acc", acc, 0)?;
        check_finite("ori", ori, 0)?;
        if self.imu_frames == 0 {
            for (window, frame) in [(&mut self.acc, acc), (&mut self.ori, ori)] {
                for slot in window.chunks_exact_mut(frame.len()) {
                    slot.copy_from_slice(frame);
                }
            }
        } else {
            shift_in(&mut self.acc, acc);
            shift_in(&mut self.ori, ori);
        }
        self.imu_frames += 1;
        Ok(())
    }

    /// The network inputs: acc, ori, s and ṡ windows (oldest first).
    pub fn window(&self) -> [&[f64]; 4] {
        [&self.acc, &self.ori, &self.s_buffer, &self.sdot_buffer]
    }

    /// The fraction of the last window's network inputs beyond the network's `ood_k` (0 when
    /// the prediction came from outside).
    pub fn ood(&self) -> f32 {
        self.ood
    }

    /// The last prediction, s and ṡ (horizon x n each; the first step as refined).
    pub fn prediction(&self) -> (&[f64], &[f64]) {
        (&self.s, &self.sdot)
    }

    /// One step on the current window: the network's prediction (or `prediction`, horizon x n
    /// each, from outside), its first step refined against `measurement` when a refiner exists
    /// and something was measured, and that first step pushed into the buffer.
    pub fn advance(
        &mut self,
        model: &Model,
        prediction: Option<(&[f64], &[f64])>,
        measurement: Option<&Measurement<'_>>,
    ) -> Result<StepStatus> {
        if self.imu_frames == 0 {
            return Err(KinError::InvalidValue {
                name: "stream",
                at: String::new(),
                reason: "no IMU frame since the reset".into(),
            });
        }
        let kn = self.horizon * self.joints;
        match prediction {
            Some((s, sdot)) => {
                expect_len("prediction s", s.len(), kn, "horizon x n")?;
                expect_len("prediction sdot", sdot.len(), kn, "horizon x n")?;
                check_finite("prediction s", s, 0)?;
                check_finite("prediction sdot", sdot, 0)?;
                self.ood = 0.0;
                self.s.copy_from_slice(s);
                self.sdot.copy_from_slice(sdot);
            }
            None => {
                let (Some(net), Some(ws)) = (&self.network, &mut self.workspace) else {
                    return Err(KinError::InvalidValue {
                        name: "prediction",
                        at: String::new(),
                        reason: "the stream has no network, so a prediction must be given".into(),
                    });
                };
                self.ood = net.forward(
                    ws,
                    &self.acc,
                    &self.ori,
                    &self.s_buffer,
                    &self.sdot_buffer,
                    &mut self.s,
                    &mut self.sdot,
                );
            }
        }
        let n = self.joints;
        // The state to refine and buffer: the prediction's first step, or for CLIK the last
        // buffered state moved on by its velocity.
        match self.source {
            BufferSource::Prediction => {
                self.first_s.copy_from_slice(&self.s[..n]);
                self.first_sdot.copy_from_slice(&self.sdot[..n]);
            }
            BufferSource::Clik { dt } => {
                let last = self.s_buffer.len() - n;
                for j in 0..n {
                    let v = self.sdot_buffer[last + j];
                    self.first_s[j] = self.s_buffer[last + j] + dt * v;
                    self.first_sdot[j] = v;
                }
            }
        }
        let mut status = StepStatus::Predicted;
        if let (Some(refiner), Some(m)) = (&mut self.refiner, measurement) {
            let l = &m.links;
            if l.mask.iter().chain(l.rotation_mask).any(|&w| w > 0.0) {
                let outcome = refiner.refine(
                    model,
                    &m.base_pose,
                    m.base_twist,
                    &mut self.first_s,
                    &mut self.first_sdot,
                    l,
                )?;
                status = StepStatus::Refined(outcome);
            }
        }
        if self.source == BufferSource::Prediction {
            self.s[..n].copy_from_slice(&self.first_s);
            self.sdot[..n].copy_from_slice(&self.first_sdot);
        }
        if let Some(gate) = &self.still {
            for (sensors, part) in &gate.parts {
                if !gate.still(sensors, self.imus, &self.acc, &self.ori) {
                    continue;
                }
                for &j in part {
                    for k in 0..self.horizon {
                        self.s[k * n + j] = self.s[j];
                        self.sdot[k * n + j] = 0.0;
                    }
                    self.first_sdot[j] = 0.0;
                }
            }
        }
        shift_in(&mut self.s_buffer, &self.first_s);
        shift_in(&mut self.sdot_buffer, &self.first_sdot);
        self.has_prediction = true;
        Ok(status)
    }

    /// Bridges `missing` frames without input: the buffer takes the last prediction's steps
    /// 2..=missing+1 and the IMU window repeats its last frame. Needs a prediction and
    /// `missing < horizon`.
    pub fn bridge(&mut self, missing: usize) -> Result<()> {
        if !self.has_prediction || missing >= self.horizon {
            return Err(KinError::InvalidValue {
                name: "t",
                at: String::new(),
                reason: format!(
                    "a gap of {missing} frames cannot be bridged (needs a prediction and fewer \
                     than {} frames); call reset()",
                    self.horizon
                ),
            });
        }
        let n = self.joints;
        for k in 1..=missing {
            shift_in(&mut self.s_buffer, &self.s[k * n..(k + 1) * n]);
            shift_in(&mut self.sdot_buffer, &self.sdot[k * n..(k + 1) * n]);
            // Shifting left by one frame leaves the last frame in the last slot: repeated.
            self.acc.copy_within(3 * self.imus.., 0);
            self.ori.copy_within(9 * self.imus.., 0);
        }
        Ok(())
    }
}

/// One recorded sequence for [`closed_loop`] (flat, row-major, T frames): IMU frames, the
/// ground-truth states of its first `window - 1` frames (the starting buffer), and per frame
/// the refinement's measurement (empty slices: no refinement; `rotation` and `rotation_mask`
/// empty: no rotation measured).
#[derive(Debug, Clone, Copy)]
pub struct Sequence<'a> {
    pub acc: &'a [f64],
    pub ori: &'a [f64],
    pub s_start: &'a [f64],
    pub sdot_start: &'a [f64],
    pub base_pose: &'a [f64],
    pub base_twist: &'a [f64],
    /// The T frames' link measurements one after another ([`LinkMeasurement::row`]).
    pub links: LinkMeasurement<'a>,
}

/// The kept predictions of one sequence's closed-loop run.
#[derive(Debug, Clone)]
pub struct ClosedLoopRun {
    /// `(T - window + 1) x keep x n`, like `sdot`.
    pub s: Vec<f64>,
    pub sdot: Vec<f64>,
    /// Steps whose refinement fell back to the prediction.
    pub fallbacks: usize,
}

/// Runs each sequence through a fresh [`Stream`] from frame `window - 1` to its end, the
/// buffer fed as `source` says (the stream's own refined first steps, or CLIK), in parallel
/// over sequences. Keeps
/// the predictions at the 0-based horizon steps `keep`: per sequence `(T - window + 1) x
/// keep x n` for s and ṡ, and the number of steps whose refinement fell back.
#[allow(clippy::too_many_arguments)]
pub fn closed_loop(
    model: &Model,
    network: &Network,
    refine: Option<(&[usize], &RefineOptions)>,
    source: BufferSource,
    still: Option<&StillGate>,
    sequences: &[Sequence<'_>],
    keep: &[usize],
) -> Result<Vec<ClosedLoopRun>> {
    let (m, imus, n, k) = (
        network.window,
        network.imus,
        network.joints,
        network.horizon,
    );
    if let Some(&step) = keep.iter().find(|&&step| step >= k) {
        return Err(KinError::InvalidValue {
            name: "steps",
            at: String::new(),
            reason: format!("step {} is beyond the horizon {k}", step + 1),
        });
    }
    if let Some((frames, options)) = refine {
        Refiner::new(model, frames, options.clone())?; // option errors before the parallel part
    }
    let d = refine.map_or(0, |(frames, _)| frames.len());
    (0..sequences.len())
        .into_par_iter()
        .map(|i| {
            let refiner = refine
                .map(|(frames, options)| Refiner::new(model, frames, options.clone()))
                .transpose()?;
            let seq = &sequences[i];
            let frames = seq.acc.len() / (3 * imus);
            expect_len("acc", seq.acc.len(), frames * 3 * imus, "T x imus x 3")?;
            expect_len("ori", seq.ori.len(), frames * 9 * imus, "T x imus x 9")?;
            if frames < m {
                return Err(KinError::InvalidValue {
                    name: "sequence",
                    at: format!("sequence {i}"),
                    reason: format!("has {frames} frames, fewer than the window {m}"),
                });
            }
            if refiner.is_some() {
                expect_len("base_pose", seq.base_pose.len(), frames * 16, "T x 4 x 4")?;
                expect_len("base_twist", seq.base_twist.len(), frames * 6, "T x 6")?;
                seq.links.check_rows(frames, d, "T")?;
            }
            let mut stream = Stream::new(Some(network.clone()), refiner, m, imus, n, k)?;
            stream.set_buffer_source(source)?;
            stream.set_still_gate(still.cloned())?;
            stream.reset(seq.s_start, seq.sdot_start)?;
            let steps = frames - m + 1;
            let (mut s_out, mut sdot_out) = (
                Vec::with_capacity(steps * keep.len() * n),
                Vec::with_capacity(steps * keep.len() * n),
            );
            let mut fallbacks = 0;
            for t in 0..frames {
                stream.push_imu(
                    &seq.acc[t * 3 * imus..(t + 1) * 3 * imus],
                    &seq.ori[t * 9 * imus..(t + 1) * 9 * imus],
                )?;
                if t + 1 < m {
                    continue;
                }
                let measurement = stream.refiner.as_ref().map(|_| Measurement {
                    base_pose: Pose::from_homogeneous(&seq.base_pose[16 * t..16 * (t + 1)]),
                    base_twist: &seq.base_twist[6 * t..6 * (t + 1)],
                    links: seq.links.row(d, t),
                });
                let status = stream.advance(model, None, measurement.as_ref())?;
                if matches!(status, StepStatus::Refined(RefineStatus::Fallback(_))) {
                    fallbacks += 1;
                }
                let (s, sdot) = stream.prediction();
                for &step in keep {
                    s_out.extend_from_slice(&s[step * n..(step + 1) * n]);
                    sdot_out.extend_from_slice(&sdot[step * n..(step + 1) * n]);
                }
            }
            Ok(ClosedLoopRun {
                s: s_out,
                sdot: sdot_out,
                fallbacks,
            })
        })
        .collect()
}
