//! Sensory processing (SP) node kinds for the rcs-core runtime (cargo feature `nodes`).
//!
//! Register them all with [`register`], then name them in a hierarchy file:
//!
//! ```
//! let mut registry = rcs_core::Registry::with_builtins();
//! rcs_vision::nodes::register(&mut registry).unwrap();
//! assert!(registry.contains("camus_flow"));
//! ```
//!
//! # Kinds
//!
//! | kind | ports (entry types) | params |
//! |---|---|---|
//! | `camus_flow` | reads `image` (`Image<u8>`, or `Arc<Image<u8>>` with `shared_input: true`); writes `flow` (`Arc<Flow>`) | `camus: CamusParams`, `shared_input: bool = false`, `width`, `height: usize = 0` |
//! | `liu_flow` | reads `image` (as above); writes `flow` (`Arc<Flow>`) | `liu: LiuParams` (`frames` at most [`MAX_LIU_FRAMES`]), `shared_input`, `width`, `height` |
//! | `flow_divergence` | reads `flow` (`Arc<Flow>`); writes `divergence` (`Arc<Image<f32>>`) | `flow_median: Option<MedianParams> = None`, `median: Option<MedianParams> = Some(default)`, `width`, `height` |
//! | `stabilizer` | reads `image` (as above); writes `stabilized` (`Arc<Image<u8>>`) and `transform` (`StabilizedFrame`) | `stabilize: StabilizeParams`, `shared_input`, `width`, `height` |
//!
//! Every parameter has a default (the algorithm's, the paper's values), so `params` may
//! be left out; an unknown field or a value out of range makes building the hierarchy
//! fail with the field named. Example: `params: (camus: (temporal_depth: 8, subsample:
//! 2), width: 64, height: 64)`.
//!
//! # Behaviour
//! - A node works only on a frame (or flow field) it has not seen yet
//!   ([`Reader::read_changed`]): run it at the rate of its input or slower; at a slower
//!   rate it skips to the newest frame, and frames in between are not seen (a
//!   flow node's "frame" is then its own sampling of the stream).
//! - `camus_flow` writes the flow of the newest frame once `temporal_depth + 1` frames
//!   have been seen (its own ring of past frames). `liu_flow` keeps a ring of the last
//!   `frames` frames and writes the flow of the window's centre frame (so it lags
//!   `frames / 2` frames behind its input). Velocities are in input pixels per frame
//!   (per frame the node saw). `flow_divergence` writes `du/dx + dv/dy` per frame,
//!   0 where the flow is invalid, filtered by the spatio-temporal median when `median`
//!   is set; `flow_median` filters the flow itself first. `stabilizer` writes each
//!   stabilized frame (it may lag, see `StabilizeParams::window_lag_frames`) and its
//!   [`StabilizedFrame`] report.
//! - Outputs are shared (`Arc`) buffers recycled by the node: once warmed up (a few
//!   outputs at a fixed size) a cycle does not allocate, provided readers do not keep
//!   more than one output alive across cycles ([`Reader::latest_arc`]); if they do,
//!   the node allocates a fresh buffer rather than overwrite one still in use. Entries
//!   written by these nodes should keep no history (a history holds old buffers).
//! - `width`, `height` (both non-zero) pre-size the buffers in `start`; otherwise they
//!   are sized from the first frame. A frame of another size re-sizes them (and
//!   allocates once).
//! - Errors (a frame too small, say) fault the node with the algorithm's message.
//!
//! Independent motion detection is the `imo_detector` kind, in [`imo`].

pub mod imo;

use std::sync::Arc;

use rcs_core::{
    Context, HierarchyTime, NodeDecl, NodeError, Params, Ports, Reader, Registry,
    SensoryProcessing, Writer,
};
use serde::Deserialize;

use crate::camus::{Camus, CamusParams};
use crate::divergence::divergence_curl_into;
use crate::error::VisionError;
use crate::flow::Flow;
use crate::image::Image;
use crate::liu::{Liu, LiuParams};
use crate::median::{FlowMedian, MedianParams, ScalarMedian};
use crate::stabilize::{StabilizeParams, StabilizedFrame, Stabilizer};

/// Kind name of the Camus flow node.
pub const CAMUS_FLOW: &str = "camus_flow";
/// Kind name of the Liu flow node.
pub const LIU_FLOW: &str = "liu_flow";
/// Kind name of the divergence node.
pub const FLOW_DIVERGENCE: &str = "flow_divergence";
/// Kind name of the stabilizer node.
pub const STABILIZER: &str = "stabilizer";
/// Largest `liu.frames` the `liu_flow` node accepts.
pub const MAX_LIU_FRAMES: usize = 9;
/// Shared output buffers per node (latest, the writer's spare, one being filled, one
/// for a reader's slack).
const POOL: usize = 4;

/// Registers every kind of this module (`camus_flow`, `liu_flow`, `flow_divergence`,
/// `stabilizer`, and [`imo`]'s `imo_detector`).
///
/// # Errors
/// [`rcs_core::Error::DuplicateKind`] when one of the names is registered already.
pub fn register(registry: &mut Registry) -> Result<(), rcs_core::Error> {
    registry.register(CAMUS_FLOW, camus_flow)?;
    registry.register(LIU_FLOW, liu_flow)?;
    registry.register(FLOW_DIVERGENCE, flow_divergence)?;
    registry.register(STABILIZER, stabilizer)?;
    imo::register(registry)?;
    Ok(())
}

fn vision_err(kind: &str, e: VisionError) -> NodeError {
    NodeError::new(format!("{kind}: {e}"))
}

fn missing() -> NodeError {
    NodeError::new("port not configured")
}

fn presize(width: usize, height: usize) -> Option<(usize, usize)> {
    (width > 0 && height > 0).then_some((width, height))
}

/// A small set of shared buffers: the node fills one no reader holds, then publishes
/// it (an `Arc` clone), so steady writing does not allocate.
#[derive(Debug)]
pub struct Recycler<T> {
    slots: Vec<Arc<T>>,
}

impl<T> Recycler<T> {
    /// `n` buffers made by `make`.
    pub fn new(n: usize, mut make: impl FnMut() -> T) -> Self {
        Recycler {
            slots: (0..n.max(1)).map(|_| Arc::new(make())).collect(),
        }
    }

    /// Index of a buffer nobody else holds (a new one, made by `make`, when all are
    /// held).
    pub fn acquire(&mut self, make: impl FnOnce() -> T) -> usize {
        match self
            .slots
            .iter_mut()
            .position(|a| Arc::get_mut(a).is_some())
        {
            Some(i) => i,
            None => {
                self.slots.push(Arc::new(make()));
                self.slots.len() - 1
            }
        }
    }

    /// The buffer `i` for writing (None when someone else holds it).
    pub fn get_mut(&mut self, i: usize) -> Option<&mut T> {
        self.slots.get_mut(i).and_then(Arc::get_mut)
    }

    /// A shared handle on buffer `i` (to write to the blackboard).
    pub fn share(&self, i: usize) -> Option<Arc<T>> {
        self.slots.get(i).cloned()
    }

    /// Applies `f` to every buffer nobody else holds (to pre-size them).
    pub fn for_each_free(&mut self, mut f: impl FnMut(&mut T)) {
        for a in &mut self.slots {
            if let Some(v) = Arc::get_mut(a) {
                f(v);
            }
        }
    }
}

/// The image input of a vision node: an entry of `Image<u8>` or `Arc<Image<u8>>`.
enum ImageInput {
    Owned(Reader<Image<u8>>),
    Shared(Reader<Arc<Image<u8>>>),
}

impl ImageInput {
    fn declare(decl: NodeDecl, shared: bool) -> NodeDecl {
        if shared {
            decl.reads::<Arc<Image<u8>>>("image")
        } else {
            decl.reads::<Image<u8>>("image")
        }
    }

    fn take(ports: &mut Ports<'_>, shared: bool) -> Result<Self, NodeError> {
        Ok(if shared {
            ImageInput::Shared(ports.reader("image")?)
        } else {
            ImageInput::Owned(ports.reader("image")?)
        })
    }

    /// Calls `f` with the newest frame and its time when it is new to this reader.
    fn with_new<R>(&mut self, f: impl FnOnce(&Image<u8>, HierarchyTime) -> R) -> Option<R> {
        match self {
            ImageInput::Owned(r) => r.read_changed().map(|g| f(&g.value, g.time)),
            ImageInput::Shared(r) => r.read_changed().map(|g| f(&g.value, g.time)),
        }
    }
}

// ---------------------------------------------------------------------------------
// camus_flow

/// Parameters of the `camus_flow` kind.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CamusNodeParams {
    /// The algorithm's parameters.
    pub camus: CamusParams,
    /// Read `Arc<Image<u8>>` (the output of `stabilizer`, say) instead of `Image<u8>`.
    pub shared_input: bool,
    /// Input frame width for pre-sizing (0: from the first frame).
    pub width: usize,
    /// Input frame height for pre-sizing (0: from the first frame).
    pub height: usize,
}

/// The `camus_flow` node: Camus correlation flow of an image stream.
pub struct CamusFlowNode {
    params: CamusNodeParams,
    camus: Camus,
    pool: Recycler<Flow>,
    input: Option<ImageInput>,
    output: Option<Writer<Arc<Flow>>>,
}

fn camus_flow(params: &Params) -> Result<NodeDecl, NodeError> {
    let p: CamusNodeParams = params.parse()?;
    let shared = p.shared_input;
    let node = CamusFlowNode::new(p)?;
    Ok(ImageInput::declare(NodeDecl::sp(node), shared).writes::<Arc<Flow>>("flow"))
}

impl CamusFlowNode {
    /// A node with validated parameters.
    ///
    /// # Errors
    /// When the Camus parameters are out of range.
    pub fn new(params: CamusNodeParams) -> Result<Self, NodeError> {
        let camus = Camus::new(params.camus.clone()).map_err(|e| vision_err(CAMUS_FLOW, e))?;
        Ok(CamusFlowNode {
            params,
            camus,
            pool: Recycler::new(POOL, || Flow::new(0, 0)),
            input: None,
            output: None,
        })
    }
}

impl SensoryProcessing for CamusFlowNode {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.input = Some(ImageInput::take(ports, self.params.shared_input)?);
        self.output = Some(ports.writer("flow")?);
        Ok(())
    }

    fn start(&mut self, _ctx: &mut Context<'_>) -> Result<(), NodeError> {
        self.camus.reset();
        if let Some((w, h)) = presize(self.params.width, self.params.height) {
            // One blank frame sizes the ring and the scratch buffers; reset forgets it.
            let blank = Image::<u8>::new(w, h);
            let mut scratch = Flow::new(0, 0);
            self.camus
                .push(&blank.view(), &mut scratch)
                .map_err(|e| vision_err(CAMUS_FLOW, e))?;
            self.camus.reset();
            let (ow, oh) = self.camus.output_size(w, h);
            self.pool.for_each_free(|f| f.resize(ow, oh));
        }
        Ok(())
    }

    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let input = self.input.as_mut().ok_or_else(missing)?;
        let out = self.output.as_mut().ok_or_else(missing)?;
        let slot = self.pool.acquire(|| Flow::new(0, 0));
        let Some(flow) = self.pool.get_mut(slot) else {
            return Ok(());
        };
        let camus = &mut self.camus;
        let ready = input.with_new(|frame, _| camus.push(&frame.view(), flow));
        match ready {
            Some(Ok(true)) => {
                if let Some(shared) = self.pool.share(slot) {
                    out.write(ctx.now(), shared);
                }
                Ok(())
            }
            Some(Ok(false)) | None => Ok(()),
            Some(Err(e)) => Err(vision_err(CAMUS_FLOW, e)),
        }
    }
}

// ---------------------------------------------------------------------------------
// liu_flow

/// Parameters of the `liu_flow` kind.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LiuNodeParams {
    /// The algorithm's parameters (`frames`: the window, at most [`MAX_LIU_FRAMES`]).
    pub liu: LiuParams,
    /// Read `Arc<Image<u8>>` instead of `Image<u8>`.
    pub shared_input: bool,
    /// Input frame width for pre-sizing (0: from the first frame).
    pub width: usize,
    /// Input frame height for pre-sizing (0: from the first frame).
    pub height: usize,
}

/// The `liu_flow` node: Liu et al. gradient flow over a window of frames.
pub struct LiuFlowNode {
    params: LiuNodeParams,
    liu: Liu,
    ring: Vec<Image<f32>>,
    head: usize,
    count: usize,
    pool: Recycler<Flow>,
    input: Option<ImageInput>,
    output: Option<Writer<Arc<Flow>>>,
}

fn liu_flow(params: &Params) -> Result<NodeDecl, NodeError> {
    let p: LiuNodeParams = params.parse()?;
    let shared = p.shared_input;
    let node = LiuFlowNode::new(p)?;
    Ok(ImageInput::declare(NodeDecl::sp(node), shared).writes::<Arc<Flow>>("flow"))
}

impl LiuFlowNode {
    /// A node with validated parameters.
    ///
    /// # Errors
    /// When the Liu parameters are out of range or `liu.frames` exceeds
    /// [`MAX_LIU_FRAMES`].
    pub fn new(params: LiuNodeParams) -> Result<Self, NodeError> {
        if params.liu.frames > MAX_LIU_FRAMES {
            return Err(NodeError::new(format!(
                "{LIU_FLOW}: liu.frames = {} is more than the node's {MAX_LIU_FRAMES}",
                params.liu.frames
            )));
        }
        let liu = Liu::new(params.liu.clone()).map_err(|e| vision_err(LIU_FLOW, e))?;
        let n = params.liu.frames;
        Ok(LiuFlowNode {
            liu,
            ring: (0..n).map(|_| Image::new(0, 0)).collect(),
            head: 0,
            count: 0,
            pool: Recycler::new(POOL, || Flow::new(0, 0)),
            input: None,
            output: None,
            params,
        })
    }
}

impl SensoryProcessing for LiuFlowNode {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.input = Some(ImageInput::take(ports, self.params.shared_input)?);
        self.output = Some(ports.writer("flow")?);
        Ok(())
    }

    fn start(&mut self, _ctx: &mut Context<'_>) -> Result<(), NodeError> {
        self.liu.reset();
        self.head = 0;
        self.count = 0;
        if let Some((w, h)) = presize(self.params.width, self.params.height) {
            for f in &mut self.ring {
                f.resize(w, h);
            }
            self.pool.for_each_free(|f| f.resize(w, h));
        }
        Ok(())
    }

    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let input = self.input.as_mut().ok_or_else(missing)?;
        let out = self.output.as_mut().ok_or_else(missing)?;
        let n = self.ring.len();
        let head = (self.head + 1) % n;
        let slot = &mut self.ring[head];
        let seen = input.with_new(|frame, _| {
            slot.resize(frame.width(), frame.height());
            for (d, &s) in slot.as_mut_slice().iter_mut().zip(frame.as_slice()) {
                *d = f32::from(s);
            }
        });
        if seen.is_none() {
            return Ok(());
        }
        self.head = head;
        // A frame of another size restarts the window.
        let size = self.ring[head].size();
        if self.count > 0 && self.ring[(head + n - 1) % n].size() != size {
            self.count = 0;
        }
        self.count = (self.count + 1).min(n);
        if self.count < n {
            return Ok(());
        }
        let ring = &self.ring;
        // Oldest first; built on the stack (no allocation).
        let views: [_; MAX_LIU_FRAMES] =
            std::array::from_fn(|i| ring[(head + 1 + i.min(n - 1)) % n].view());
        let slot = self.pool.acquire(|| Flow::new(0, 0));
        let Some(flow) = self.pool.get_mut(slot) else {
            return Ok(());
        };
        self.liu
            .compute_into(&views[..n], n / 2, flow)
            .map_err(|e| vision_err(LIU_FLOW, e))?;
        if let Some(shared) = self.pool.share(slot) {
            out.write(ctx.now(), shared);
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------
// flow_divergence

/// Parameters of the `flow_divergence` kind.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DivergenceNodeParams {
    /// Spatio-temporal median of the flow before differentiating (None: none).
    pub flow_median: Option<MedianParams>,
    /// Spatio-temporal median of the divergence field (None: none).
    pub median: Option<MedianParams>,
    /// Flow field width for pre-sizing (0: from the first field).
    pub width: usize,
    /// Flow field height for pre-sizing (0: from the first field).
    pub height: usize,
}

impl Default for DivergenceNodeParams {
    fn default() -> Self {
        DivergenceNodeParams {
            flow_median: None,
            median: Some(MedianParams::default()),
            width: 0,
            height: 0,
        }
    }
}

/// The `flow_divergence` node: divergence of a flow field, median filtered.
pub struct DivergenceNode {
    params: DivergenceNodeParams,
    flow_median: Option<FlowMedian>,
    median: Option<ScalarMedian>,
    filtered: Flow,
    div: Image<f32>,
    curl: Image<f32>,
    valid: Image<u8>,
    valid_out: Image<u8>,
    pool: Recycler<Image<f32>>,
    input: Option<Reader<Arc<Flow>>>,
    output: Option<Writer<Arc<Image<f32>>>>,
}

fn flow_divergence(params: &Params) -> Result<NodeDecl, NodeError> {
    let p: DivergenceNodeParams = params.parse()?;
    let node = DivergenceNode::new(p)?;
    Ok(NodeDecl::sp(node)
        .reads::<Arc<Flow>>("flow")
        .writes::<Arc<Image<f32>>>("divergence"))
}

impl DivergenceNode {
    /// A node with validated parameters.
    ///
    /// # Errors
    /// When a median window is out of range.
    pub fn new(params: DivergenceNodeParams) -> Result<Self, NodeError> {
        let e = |e| vision_err(FLOW_DIVERGENCE, e);
        let flow_median = params
            .flow_median
            .clone()
            .map(FlowMedian::new)
            .transpose()
            .map_err(e)?;
        let median = params
            .median
            .clone()
            .map(ScalarMedian::new)
            .transpose()
            .map_err(e)?;
        Ok(DivergenceNode {
            params,
            flow_median,
            median,
            filtered: Flow::new(0, 0),
            div: Image::new(0, 0),
            curl: Image::new(0, 0),
            valid: Image::new(0, 0),
            valid_out: Image::new(0, 0),
            pool: Recycler::new(POOL, || Image::new(0, 0)),
            input: None,
            output: None,
        })
    }

    fn size_to(&mut self, w: usize, h: usize) {
        self.div.resize(w, h);
        self.curl.resize(w, h);
        self.valid.resize(w, h);
        self.valid_out.resize(w, h);
    }
}

impl SensoryProcessing for DivergenceNode {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.input = Some(ports.reader("flow")?);
        self.output = Some(ports.writer("divergence")?);
        Ok(())
    }

    fn start(&mut self, _ctx: &mut Context<'_>) -> Result<(), NodeError> {
        if let Some(m) = &mut self.flow_median {
            m.reset();
        }
        if let Some(m) = &mut self.median {
            m.reset();
        }
        if let Some((w, h)) = presize(self.params.width, self.params.height) {
            self.size_to(w, h);
            self.filtered.resize(w, h);
            self.pool.for_each_free(|d| d.resize(w, h));
        }
        Ok(())
    }

    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let input = self.input.as_mut().ok_or_else(missing)?;
        let Some(guard) = input.read_changed() else {
            return Ok(());
        };
        let e = |e| vision_err(FLOW_DIVERGENCE, e);
        let raw: &Flow = &guard.value;
        let flow = match &mut self.flow_median {
            Some(m) => {
                m.push(raw, &mut self.filtered).map_err(e)?;
                &self.filtered
            }
            None => raw,
        };
        let (w, h) = flow.size();
        self.div.resize(w, h);
        self.curl.resize(w, h);
        self.valid.resize(w, h);
        divergence_curl_into(
            flow,
            &mut self.div.view_mut(),
            &mut self.curl.view_mut(),
            &mut self.valid.view_mut(),
        )
        .map_err(e)?;
        drop(guard);
        let slot = self.pool.acquire(|| Image::new(0, 0));
        let Some(out) = self.pool.get_mut(slot) else {
            return Ok(());
        };
        match &mut self.median {
            Some(m) => m
                .push(&self.div, &self.valid, out, &mut self.valid_out)
                .map_err(e)?,
            None => {
                out.resize(w, h);
                out.as_mut_slice().copy_from_slice(self.div.as_slice());
            }
        }
        if let Some(shared) = self.pool.share(slot) {
            self.output
                .as_mut()
                .ok_or_else(missing)?
                .write(ctx.now(), shared);
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------
// stabilizer

/// Parameters of the `stabilizer` kind.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StabilizerNodeParams {
    /// The algorithm's parameters.
    pub stabilize: StabilizeParams,
    /// Read `Arc<Image<u8>>` instead of `Image<u8>`.
    pub shared_input: bool,
    /// Input frame width for pre-sizing (0: from the first frame).
    pub width: usize,
    /// Input frame height for pre-sizing (0: from the first frame).
    pub height: usize,
}

/// The `stabilizer` node: electronic image stabilization of an image stream.
pub struct StabilizerNode {
    params: StabilizerNodeParams,
    stabilizer: Stabilizer,
    pool: Recycler<Image<u8>>,
    input: Option<ImageInput>,
    output: Option<Writer<Arc<Image<u8>>>>,
    transform: Option<Writer<StabilizedFrame>>,
}

fn stabilizer(params: &Params) -> Result<NodeDecl, NodeError> {
    let p: StabilizerNodeParams = params.parse()?;
    let shared = p.shared_input;
    let node = StabilizerNode::new(p)?;
    Ok(ImageInput::declare(NodeDecl::sp(node), shared)
        .writes::<Arc<Image<u8>>>("stabilized")
        .writes::<StabilizedFrame>("transform"))
}

impl StabilizerNode {
    /// A node with validated parameters.
    ///
    /// # Errors
    /// When the stabilization parameters are out of range.
    pub fn new(params: StabilizerNodeParams) -> Result<Self, NodeError> {
        let stabilizer =
            Stabilizer::new(params.stabilize.clone()).map_err(|e| vision_err(STABILIZER, e))?;
        Ok(StabilizerNode {
            params,
            stabilizer,
            pool: Recycler::new(POOL, || Image::new(0, 0)),
            input: None,
            output: None,
            transform: None,
        })
    }
}

impl SensoryProcessing for StabilizerNode {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.input = Some(ImageInput::take(ports, self.params.shared_input)?);
        self.output = Some(ports.writer("stabilized")?);
        self.transform = Some(ports.writer("transform")?);
        Ok(())
    }

    fn start(&mut self, _ctx: &mut Context<'_>) -> Result<(), NodeError> {
        self.stabilizer.reset();
        if let Some((w, h)) = presize(self.params.width, self.params.height) {
            self.pool.for_each_free(|d| d.resize(w, h));
        }
        Ok(())
    }

    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let input = self.input.as_mut().ok_or_else(missing)?;
        let slot = self.pool.acquire(|| Image::new(0, 0));
        let Some(out) = self.pool.get_mut(slot) else {
            return Ok(());
        };
        let stabilizer = &mut self.stabilizer;
        let result = input.with_new(|frame, _| {
            out.resize(frame.width(), frame.height());
            stabilizer.process(&frame.view(), &mut out.view_mut())
        });
        match result {
            None | Some(Ok(None)) => Ok(()),
            Some(Err(e)) => Err(vision_err(STABILIZER, e)),
            Some(Ok(Some(report))) => {
                if let Some(shared) = self.pool.share(slot) {
                    self.output
                        .as_mut()
                        .ok_or_else(missing)?
                        .write(ctx.now(), shared);
                }
                self.transform
                    .as_mut()
                    .ok_or_else(missing)?
                    .write(ctx.now(), report);
                Ok(())
            }
        }
    }
}
