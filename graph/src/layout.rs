//! The viewer layout (a Rerun blueprint) that every run's recording opens with, defined here and
//! nowhere else. The launcher sends it into the run's recording before any stage starts
//! ([`send_layout`]): as `<out>/rerun/troupe.blueprint.rrd` beside the stages' files, or to the
//! viewer `--rerun connect` streams to.
//!
//! ```text
//! +---------------------------------+-----------------------------------+
//! | [Image] Part masks              | [3D scene] Refine 3D  Contact 3D  |
//! |  the photo, masks, keypoints    |  camera, image, final meshes      |
//! +----------------+----------------+-----------------+-----------------+
//! | Stage timings  | [Refine loss]  | Contact         | Stage logs      |
//! |  ms per frame  |  Refine terms  |  signature      |                 |
//! +----------------+----------------+-----------------+-----------------+
//! ```
//!
//! Each view is a [`LayoutView`] in [`VIEWS`]; the end-to-end test `tests/tests/layout.rs` runs the
//! pipeline and checks that every rule of every view names an entity path some stage logged, so a
//! stage that renames what it logs fails a test instead of leaving an empty view.

use crate::recording::rerun;
use rerun::blueprint::components::PanelState;
use rerun::blueprint::{
    BarChartView, Blueprint, BlueprintPanel, ContainerLike, Horizontal, SelectionPanel,
    Spatial2DView, Spatial3DView, Tabs, TextLogView, TimePanel, TimeSeriesView, Vertical,
};

/// The file the launcher writes the layout to, in the recording's folder (stage ids cannot hold a
/// `.`, so no stage's `<stage>.rrd` can be this file).
pub const LAYOUT_FILE: &str = "troupe.blueprint.rrd";

/// The timeline the viewer starts on.
pub const TIMELINE: &str = "frame";

/// What kind of Rerun view a [`LayoutView`] is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ViewKind {
    Spatial2D,
    Spatial3D,
    TimeSeries,
    BarChart,
    TextLog,
}

/// One view of the layout: its kind, title, space origin and contents (Rerun entity path rules,
/// `+ path`, `- path`, `path/**` for a whole subtree, `$origin` for the origin).
#[derive(Debug, Clone, Copy)]
pub struct LayoutView {
    pub kind: ViewKind,
    pub name: &'static str,
    pub origin: &'static str,
    pub contents: &'static [&'static str],
}

impl LayoutView {
    /// The view's rules with `$origin` written out: (include?, path, whole subtree?).
    pub fn rules(&self) -> Vec<(bool, String, bool)> {
        self.contents
            .iter()
            .map(|rule| {
                let rule = rule.trim();
                let (include, rest) = match rule.strip_prefix('-') {
                    Some(rest) => (false, rest),
                    None => (true, rule.strip_prefix('+').unwrap_or(rule)),
                };
                let path = rest.trim().replace("$origin", self.origin);
                let (path, subtree) = match path.strip_suffix("/**") {
                    Some(p) => (p.to_string(), true),
                    None => (path, false),
                };
                (include, path.trim_start_matches('/').to_string(), subtree)
            })
            .collect()
    }

    fn view(&self) -> ContainerLike {
        let (name, origin, contents) = (self.name, self.origin, self.contents.iter().copied());
        match self.kind {
            ViewKind::Spatial2D => Spatial2DView::new(name)
                .with_origin(origin)
                .with_contents(contents)
                .into(),
            ViewKind::Spatial3D => Spatial3DView::new(name)
                .with_origin(origin)
                .with_contents(contents)
                .into(),
            ViewKind::TimeSeries => TimeSeriesView::new(name)
                .with_origin(origin)
                .with_contents(contents)
                .into(),
            ViewKind::BarChart => BarChartView::new(name)
                .with_origin(origin)
                .with_contents(contents)
                .into(),
            ViewKind::TextLog => TextLogView::new(name)
                .with_origin(origin)
                .with_contents(contents)
                .into(),
        }
    }
}

/// The photo with everyone's mask, box, detected keypoints (coloured, with the skeleton) and the
/// fitted body's keypoints (white): does the first stage see the people right?
pub const IMAGE: LayoutView = LayoutView {
    kind: ViewKind::Spatial2D,
    name: "Image: masks and keypoints",
    origin: "world/camera/image",
    contents: &["+ $origin/**", "- $origin/part_masks"],
};

/// The photo with the 75 body regions each pixel was given (preprocess's part masks).
pub const PART_MASKS: LayoutView = LayoutView {
    kind: ViewKind::Spatial2D,
    name: "Part masks",
    origin: "world/camera/image",
    contents: &["+ $origin", "+ $origin/part_masks"],
};

/// The scene in the camera's frame: the camera and its image, the final meshes export wrote (the
/// clothed surfaces, or the bodies), the initial bodies (translucent) and 3D landmarks.
pub const SCENE: LayoutView = LayoutView {
    kind: ViewKind::Spatial3D,
    name: "3D scene",
    origin: "world",
    contents: &[
        "+ $origin/**",
        "- $origin/refine/**",
        "- $origin/contact/**",
        "- $origin/camera/image/part_masks",
        "- $origin/camera/image/people/**",
    ],
};

/// The bodies refine changed: before (faint) and after, with the camera.
pub const REFINE_3D: LayoutView = LayoutView {
    kind: ViewKind::Spatial3D,
    name: "Refine: before (faint) and after",
    origin: "world",
    contents: &["+ $origin/camera", "+ $origin/refine/**"],
};

/// The bodies contact read, coloured by predicted contact (grey 0, red 1).
pub const CONTACT_3D: LayoutView = LayoutView {
    kind: ViewKind::Spatial3D,
    name: "Contact: regions predicted to touch",
    origin: "world",
    contents: &["+ $origin/camera", "+ $origin/contact/**"],
};

/// Each pair's 75 x 75 contact signature (rows: regions of the first person).
pub const SIGNATURE: LayoutView = LayoutView {
    kind: ViewKind::Spatial2D,
    name: "Contact signature",
    origin: "contact/signature",
    contents: &["+ $origin/**"],
};

/// Every stage's handler time per frame, in milliseconds (the stage runtime's `timing/<stage>`).
pub const TIMINGS: LayoutView = LayoutView {
    kind: ViewKind::TimeSeries,
    name: "Stage time per frame (ms)",
    origin: "timing",
    contents: &["+ $origin/**"],
};

/// Refine's objective per iteration (both phases) of each group, at the current frame.
pub const REFINE_LOSS: LayoutView = LayoutView {
    kind: ViewKind::BarChart,
    name: "Refine: objective per iteration",
    origin: "refine/loss",
    contents: &["+ $origin/**"],
};

/// Refine's loss terms per iteration: plotted against iterations on the `iteration` timeline.
pub const REFINE_TERMS: LayoutView = LayoutView {
    kind: ViewKind::TimeSeries,
    name: "Refine: terms (timeline `iteration`)",
    origin: "refine",
    contents: &["+ $origin/**", "- $origin/loss/**", "- $origin/log"],
};

/// Every stage's text log.
pub const LOGS: LayoutView = LayoutView {
    kind: ViewKind::TextLog,
    name: "Stage logs",
    origin: "/",
    contents: &["+ $origin/**"],
};

/// Every view of the layout.
pub const VIEWS: [LayoutView; 10] = [
    IMAGE,
    PART_MASKS,
    SCENE,
    REFINE_3D,
    CONTACT_3D,
    SIGNATURE,
    TIMINGS,
    REFINE_LOSS,
    REFINE_TERMS,
    LOGS,
];

/// The layout as a Rerun blueprint (the sketch at the top of this module).
pub fn blueprint() -> Blueprint {
    let tabs = |views: &[LayoutView]| -> ContainerLike {
        Tabs::new(views.iter().map(LayoutView::view)).into()
    };
    let left = Vertical::new([
        tabs(&[IMAGE, PART_MASKS]),
        Horizontal::new([TIMINGS.view(), tabs(&[REFINE_LOSS, REFINE_TERMS])]).into(),
    ])
    .with_row_shares([3.0, 2.0]);
    let right = Vertical::new([
        tabs(&[SCENE, REFINE_3D, CONTACT_3D]),
        Horizontal::new([SIGNATURE.view(), LOGS.view()]).into(),
    ])
    .with_row_shares([3.0, 2.0]);
    Blueprint::new(Horizontal::new([left.into(), right.into()]))
        .with_auto_views(false)
        .with_blueprint_panel(BlueprintPanel::new().with_state(PanelState::Collapsed))
        .with_selection_panel(SelectionPanel::new().with_state(PanelState::Collapsed))
        .with_time_panel(
            TimePanel::new()
                .with_timeline(TIMELINE)
                .with_state(PanelState::Collapsed),
        )
}

/// Sends [`blueprint`] into the recording `recording_id` (application [`APPLICATION_ID`]), made the
/// active and the default layout. For `Save`, writes `dir/`[`LAYOUT_FILE`] and returns `None`; for
/// `Connect`, returns the stream to keep until the run ends (dropping it flushes it to the viewer).
///
/// [`APPLICATION_ID`]: crate::recording::APPLICATION_ID
pub fn send_layout(
    sink: &crate::recording::RerunSink,
    recording_id: &str,
) -> Result<Option<rerun::RecordingStream>, String> {
    use crate::recording::{RerunSink, APPLICATION_ID};
    let builder = rerun::RecordingStreamBuilder::new(APPLICATION_ID)
        .recording_id(recording_id)
        .with_blueprint(blueprint());
    match sink {
        RerunSink::Off => Ok(None),
        RerunSink::Save { dir } => {
            std::fs::create_dir_all(dir)
                .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
            let path = dir.join(LAYOUT_FILE);
            let stream = builder
                .save(&path)
                .map_err(|e| format!("cannot write the viewer layout {}: {e}", path.display()))?;
            stream
                .flush_blocking()
                .map_err(|e| format!("cannot write the viewer layout {}: {e}", path.display()))?;
            Ok(None)
        }
        RerunSink::Connect { url } => builder
            .connect_grpc_opts(url.clone())
            .map(Some)
            .map_err(|e| format!("cannot connect to the Rerun viewer at {url}: {e}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rules_resolve_the_origin() {
        assert_eq!(
            IMAGE.rules(),
            vec![
                (true, "world/camera/image".to_string(), true),
                (false, "world/camera/image/part_masks".to_string(), false),
            ]
        );
        assert_eq!(LOGS.rules(), vec![(true, String::new(), true)]);
    }

    #[test]
    fn view_names_are_unique() {
        let names: std::collections::BTreeSet<_> = VIEWS.iter().map(|v| v.name).collect();
        assert_eq!(names.len(), VIEWS.len(), "two views share a name");
    }
}
