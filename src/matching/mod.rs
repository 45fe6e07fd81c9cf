//! Dual-softmax mutual nearest neighbour matching of RDD descriptors.
