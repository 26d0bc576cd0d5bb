//! Datasets on disk: folders of BEV images with poses.

mod kitti_bev;

pub use kitti_bev::{BevSequence, DatasetError, FrameRange};
