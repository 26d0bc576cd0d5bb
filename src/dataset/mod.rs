//! Datasets on disk: folders of BEV images with poses.

mod kitti_bev;

pub use kitti_bev::{read_poses, read_positions, BevSequence, DatasetError, FrameRange, Pose};
