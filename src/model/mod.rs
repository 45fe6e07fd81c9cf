//! The RDD network: descriptor branch (backbone, deformable encoder, descriptor
//! map, matchability) and keypoint branch (score map, DKD), in candle.
pub mod checkpoint;
pub mod pickle;
