//! The `imo_detector` SP node: independently moving objects seen from a moving camera
//! ([`crate::imo`]).
//!
//! | kind | ports (entry types) | params |
//! |---|---|---|
//! | `imo_detector` | reads `image` (`Image<u8>`, or `Arc<Image<u8>>` with `shared_input: true`); writes `detections` (`Arc<ImoDetections>`) | `imo: ImoParams`, `shared_input: bool = false`, `width`, `height: usize = 0` |
//!
//! Per new frame it writes one [`ImoDetections`]: the objects (box, centroid, area,
//! mean residual motion, confidence, age), the camera motion removed, the focus of
//! expansion and the full-resolution mask. The first frame writes a record with no
//! objects. Outputs are recycled shared buffers as in the other vision nodes: once
//! warmed up a cycle does not allocate, provided readers keep at most one output
//! alive across cycles. Register the kind with [`register`] (the module's
//! [`super::register`] does not include it).

use std::sync::Arc;

use rcs_core::{Context, NodeDecl, NodeError, Params, Ports, Registry, SensoryProcessing, Writer};
use serde::Deserialize;

use super::{ImageInput, POOL, Recycler, missing, presize, vision_err};
use crate::image::Image;
use crate::imo::{ImoDetections, ImoDetector, ImoParams};

/// Kind name of the independent-motion node.
pub const IMO_DETECTOR: &str = "imo_detector";

/// Registers the `imo_detector` kind.
///
/// # Errors
/// [`rcs_core::Error::DuplicateKind`] when the name is registered already.
pub fn register(registry: &mut Registry) -> Result<(), rcs_core::Error> {
    registry.register(IMO_DETECTOR, imo_detector)?;
    Ok(())
}

/// Parameters of the `imo_detector` kind.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImoNodeParams {
    /// The algorithm's parameters.
    pub imo: ImoParams,
    /// Read `Arc<Image<u8>>` instead of `Image<u8>`.
    pub shared_input: bool,
    /// Input frame width for pre-sizing (0: from the first frame).
    pub width: usize,
    /// Input frame height for pre-sizing (0: from the first frame).
    pub height: usize,
}

/// The `imo_detector` node.
pub struct ImoNode {
    params: ImoNodeParams,
    detector: ImoDetector,
    pool: Recycler<ImoDetections>,
    input: Option<ImageInput>,
    output: Option<Writer<Arc<ImoDetections>>>,
}

fn imo_detector(params: &Params) -> Result<NodeDecl, NodeError> {
    let p: ImoNodeParams = params.parse()?;
    let shared = p.shared_input;
    let node = ImoNode::new(p)?;
    Ok(ImageInput::declare(NodeDecl::sp(node), shared).writes::<Arc<ImoDetections>>("detections"))
}

impl ImoNode {
    /// A node with validated parameters.
    ///
    /// # Errors
    /// When the detector's parameters are out of range.
    pub fn new(params: ImoNodeParams) -> Result<Self, NodeError> {
        let detector =
            ImoDetector::new(params.imo.clone()).map_err(|e| vision_err(IMO_DETECTOR, e))?;
        Ok(ImoNode {
            params,
            detector,
            pool: Recycler::new(POOL, ImoDetections::new),
            input: None,
            output: None,
        })
    }
}

impl SensoryProcessing for ImoNode {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.input = Some(ImageInput::take(ports, self.params.shared_input)?);
        self.output = Some(ports.writer("detections")?);
        Ok(())
    }

    fn start(&mut self, _ctx: &mut Context<'_>) -> Result<(), NodeError> {
        self.detector.reset();
        if let Some((w, h)) = presize(self.params.width, self.params.height) {
            self.pool.for_each_free(|d| d.mask.resize(w, h));
        }
        Ok(())
    }

    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let input = self.input.as_mut().ok_or_else(missing)?;
        let slot = self.pool.acquire(ImoDetections::new);
        let Some(out) = self.pool.get_mut(slot) else {
            return Ok(());
        };
        let detector = &mut self.detector;
        match input.with_new(|frame: &Image<u8>, _| detector.process(&frame.view(), out)) {
            None => Ok(()),
            Some(Err(e)) => Err(vision_err(IMO_DETECTOR, e)),
            Some(Ok(())) => {
                if let Some(shared) = self.pool.share(slot) {
                    self.output
                        .as_mut()
                        .ok_or_else(missing)?
                        .write(ctx.now(), shared);
                }
                Ok(())
            }
        }
    }
}
