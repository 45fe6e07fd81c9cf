//! The integration tests, as one binary: one module a subject, their
//! shared helpers in `support` (one link of the crate instead of one a
//! file).
mod support;

mod cameras_vs_colmap;
mod checkpoint_loading;
mod cli_model;
mod colmap_database;
mod colmap_round_trip;
mod default_model_end_to_end;
mod demo;
mod extract_bad_input;
mod extract_colmap;
mod extract_masks;
mod extract_options;
mod extract_resume;
mod geometry_synthetic;
mod geometry_vs_pycolmap;
mod match_cli;
mod match_end_to_end;
mod match_resume;
mod match_vs_pycolmap;
mod matcher_parity;
mod model_full_size;
mod model_parity;
mod pairs;
mod retrieval_real;
mod semi_dense;
mod sharded_run;
mod show_pictures;
mod spatial_pairs;
mod train_autograd;
mod train_kernel_paths;
mod train_loss_decreases;
mod train_resume;
mod train_scene_pairs;
mod train_stage2;
