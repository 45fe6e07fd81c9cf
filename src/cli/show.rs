//! `rdd-colmap show`: PNG pictures of a database's matches, keypoints and
//! match matrix ([`rdd_colmap::show`]).
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Subcommand;
use rdd_colmap::colmap::Database;
use rdd_colmap::show::keypoints::draw_keypoints;
use rdd_colmap::show::matrix::draw_matrix;
use rdd_colmap::show::pair::{draw_pair, PairOptions};

#[derive(clap::Args)]
pub struct Args {
    /// The COLMAP database.
    #[arg(long, visible_alias = "database_path", value_name = "PATH")]
    database: PathBuf,
    /// The PNG file to write.
    #[arg(long, short, value_name = "FILE.png")]
    output: PathBuf,
    #[command(subcommand)]
    picture: Picture,
}

#[derive(Subcommand)]
enum Picture {
    /// Two images side by side with their verified matches (green).
    Pair {
        /// The images' folder (COLMAP's --image_path).
        #[arg(long, visible_alias = "image_path", value_name = "DIR")]
        image_path: PathBuf,
        /// Also draw the matches verification rejected (red).
        #[arg(long)]
        rejected: bool,
        /// Height of the picture at most, pixels.
        #[arg(long, default_value_t = 800)]
        max_height: u32,
        /// The two image names, as the database has them.
        #[arg(num_args = 2, value_names = ["IMAGE1", "IMAGE2"])]
        names: Vec<String>,
    },
    /// One image with its keypoints.
    Keypoints {
        #[arg(long, visible_alias = "image_path", value_name = "DIR")]
        image_path: PathBuf,
        /// Longer side of the picture at most, pixels.
        #[arg(long, default_value_t = 1600)]
        max_size: u32,
        name: String,
    },
    /// Every pair's inlier count as a heat map, images in name order.
    Matrix,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let (database, output) = (&args.database, &args.output);
    let db = Database::open_read_only(database).with_context(|| format!("opening {}", database.display()))?;
    let (canvas, summary) = match &args.picture {
        Picture::Pair { image_path, rejected, max_height, names } => {
            let options = PairOptions { max_height: *max_height, rejected: *rejected };
            let picture = draw_pair(&db, image_path, [&names[0], &names[1]], options)?;
            let summary = format!("{} verified matches, {} rejected", picture.inliers, picture.rejected);
            (picture.canvas, summary)
        }
        Picture::Keypoints { image_path, max_size, name } => {
            let (canvas, count) = draw_keypoints(&db, image_path, name, *max_size)?;
            (canvas, format!("{count} keypoints"))
        }
        Picture::Matrix => {
            let (canvas, names) = draw_matrix(&db)?;
            (canvas, format!("{} images in name order", names.len()))
        }
    };
    canvas.save(output)?;
    eprintln!("{}: {}x{} px, {summary}", output.display(), canvas.width(), canvas.height());
    Ok(ExitCode::SUCCESS)
}
