//! `demo`: the whole pipeline on a synthetic scene, with no files needed.
//!
//! A room corner with a box, each face one of the embedded photos of
//! `fixtures/training-photos/` ([`texture`], [`scene`]), is rendered by
//! exact ray casting ([`render`]) from a ring of pinhole cameras with known
//! poses ([`camera`]) into `DIR/images/` and `DIR/cameras.txt` ([`views`]).
//! The `demo` subcommand then extracts and matches them as `extract` and
//! `match` do, and hands the database to COLMAP's mapper ([`mapper`]).
pub mod camera;
pub mod error;
pub mod mapper;
pub mod render;
pub mod scene;
pub mod texture;
pub mod views;

pub use error::{DemoError, Result};
pub use views::{image_folder, write_views, View, ViewOptions};
