//! COLMAP database (both schema generations) and camera models.
