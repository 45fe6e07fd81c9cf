//! Two-view geometry estimators, mirroring COLMAP's (essential, fundamental, homography, LO-RANSAC).
