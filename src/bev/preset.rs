//! Named projections: the one place a preset name becomes [`BevParams`].

use serde::{Deserialize, Serialize};

use super::BevParams;

/// A named projection.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub(crate) enum Preset {
    /// The published facts (open3d voxel downsample at 0.4 m, no ground removal).
    #[default]
    Default,
    /// The variant that reproduces the published KITTI images (docs/bev.md).
    KittiPublished,
}

impl Preset {
    /// Every preset, for messages.
    pub(crate) const ALL: [Preset; 2] = [Preset::Default, Preset::KittiPublished];

    /// Its name in configs and on the command line.
    pub(crate) fn name(self) -> &'static str {
        match self {
            Preset::Default => "default",
            Preset::KittiPublished => "kitti-published",
        }
    }

    /// Its parameters.
    pub(crate) fn params(self) -> BevParams {
        match self {
            Preset::Default => BevParams::default(),
            Preset::KittiPublished => BevParams::kitti_published_images(),
        }
    }

    /// The preset whose parameters are exactly `params`, if any.
    pub(crate) fn of(params: &BevParams) -> Option<Preset> {
        Preset::ALL.into_iter().find(|p| &p.params() == params)
    }
}

impl std::str::FromStr for Preset {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Preset::ALL.into_iter().find(|p| p.name() == s).ok_or_else(|| {
            let names: Vec<&str> = Preset::ALL.iter().map(|p| p.name()).collect();
            format!("unknown BEV preset '{s}' ({})", names.join(", "))
        })
    }
}

/// A projection for messages: its preset name, or its parameters as JSON.
pub(crate) fn describe(params: &BevParams) -> String {
    match Preset::of(params) {
        Some(p) => format!("preset {}", p.name()),
        None => format!("params {}", serde_json::to_string(params).unwrap_or_else(|e| e.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_presets_differ() {
        for p in Preset::ALL {
            assert_eq!(p.name().parse::<Preset>().unwrap(), p);
            assert_eq!(Preset::of(&p.params()), Some(p));
        }
        assert_ne!(Preset::Default.params(), Preset::KittiPublished.params());
        assert!("kitti".parse::<Preset>().unwrap_err().contains("kitti-published"));
        let odd = BevParams { cap: 3, ..BevParams::default() };
        assert!(describe(&odd).starts_with("params {"));
    }
}
