//! Datasets on disk: folders of BEV images with poses.

mod kitti_bev;

pub use kitti_bev::{read_positions, BevSequence, DatasetError, FrameRange};
