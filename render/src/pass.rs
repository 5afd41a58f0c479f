//! What every pass of a frame shares: it records its part of one view of a [`FramePlan`]
//! (`plan`) into the frame's command encoder, reading the view's plan and its own resources
//! for that view.
//!
//! A pass is made once per device (pipelines, shared buffers); its resources for one camera at
//! one size are made once by the pass and held in that camera's `FrameTargets`. The renderer
//! runs the plan: every view's `prepare` (before the shared shadow maps), then every view's
//! `record`. A view of several cameras is a plan with several views; no pass knows how many
//! there are.
//!
//! [`FramePlan`]: super::plan::FramePlan

use super::plan::ViewPlan;

/// One pass of a frame.
pub(super) trait Pass {
    /// What the pass reads and writes for one view: its own per-view resources, and what it
    /// takes of the view's inputs or of other passes' resources.
    type View<'v>;

    /// Records the pass's work that must come before the frame's shadow maps (the key, the
    /// silhouette capture). Nothing by default.
    fn prepare(
        &mut self,
        _encoder: &mut wgpu::CommandEncoder,
        _plan: &ViewPlan,
        _view: Self::View<'_>,
    ) {
    }

    /// Records the pass's work after the shadow maps, as the view's plan says: nothing where
    /// the plan leaves the pass out.
    fn record(&mut self, encoder: &mut wgpu::CommandEncoder, plan: &ViewPlan, view: Self::View<'_>);
}
