//! Named projections: the one place a preset name becomes [`BevParams`].

use serde::{Deserialize, Serialize};

use super::BevParams;

/// A named projection.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub(crate) enum Preset {
    /// The published images' recipe above the ground estimated from each scan, for any mounting
    /// (the default: docs/bev.md, "Ground for any mounting").
    #[default]
    #[serde(alias = "default")]
    AboveGround,
    /// The variant that reproduces the published KITTI images (docs/bev.md): KITTI's mounting.
    KittiPublished,
    /// The published facts (open3d voxel downsample at 0.4 m, no ground removal): the default
    /// before the ground was estimated.
    PublishedFacts,
}

impl Preset {
    /// Every preset, for messages.
    pub(crate) const ALL: [Preset; 3] = [Preset::AboveGround, Preset::KittiPublished, Preset::PublishedFacts];

    /// Its name in configs and on the command line.
    pub(crate) fn name(self) -> &'static str {
        match self {
            Preset::AboveGround => "above-ground",
            Preset::KittiPublished => "kitti-published",
            Preset::PublishedFacts => "published-facts",
        }
    }

    /// Its parameters.
    pub(crate) fn params(self) -> BevParams {
        match self {
            Preset::AboveGround => BevParams::above_ground(),
            Preset::KittiPublished => BevParams::kitti_published_images(),
            Preset::PublishedFacts => BevParams::default(),
        }
    }

    /// The preset that projects as `params` do, if any.
    pub(crate) fn of(params: &BevParams) -> Option<Preset> {
        Preset::ALL.into_iter().find(|p| p.params().same_projection(params))
    }
}

impl std::str::FromStr for Preset {
    type Err = String;

    /// A preset by name; `default` names the default one.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "default" {
            return Ok(Preset::default());
        }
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
    use crate::bev::projection::Ground;

    #[test]
    fn names_round_trip_and_presets_differ() {
        for p in Preset::ALL {
            assert_eq!(p.name().parse::<Preset>().unwrap(), p);
            assert_eq!(Preset::of(&p.params()), Some(p));
        }
        assert_ne!(Preset::AboveGround.params(), Preset::KittiPublished.params());
        assert_eq!("default".parse::<Preset>().unwrap(), Preset::AboveGround);
        let old_spelling =
            BevParams { ground: Ground::HeightCut { z_min: -1.2 }, ..BevParams::kitti_published_images() };
        assert_eq!(Preset::of(&old_spelling), Some(Preset::KittiPublished), "maps built with z > -1.2");
        assert!("kitti".parse::<Preset>().unwrap_err().contains("kitti-published"));
        let odd = BevParams { cap: 3, ..BevParams::default() };
        assert_eq!(
            Preset::of(&BevParams { ground: Ground::HeightCut { z_min: -1.0 }, ..BevParams::kitti_published_images() }),
            None
        );
        assert!(describe(&odd).starts_with("params {"));
    }
}
