//! Diagnostic scene: a colour gradient (red = x, green = y) on which the gaze cell can be read
//! off any glimpse, so that localization is trivial and only the RL loop is under test.
//!
//! ```sh
//! cargo run --release -p cawm-trainer --example gradient_scene -- /tmp/synth
//! cargo run --release -p cawm-trainer -- train --preset small --variant byol --tasks 0 \
//!     --set manifest=/tmp/synth/tasks.toml --episodes 1200 --out runs/synth
//! ```
//!
//! Measured (README, "Why these defaults"): PPO alone reaches 100% success here in about
//! 1150 episodes, against 11.6% for the random policy.
use cawm_core::env::{SCENE_HEIGHT, SCENE_WIDTH};
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = PathBuf::from(std::env::args().nth(1).ok_or("usage: gradient_scene DIR")?);
    std::fs::create_dir_all(&dir)?;
    let (w, h) = (SCENE_WIDTH as u32, SCENE_HEIGHT as u32);
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([(x * 255 / (w - 1)) as u8, (y * 255 / (h - 1)) as u8, 128])
    });
    img.save(dir.join("gradient.png"))?;
    let manifest = "version = 1\n\n[[task]]\nname = \"gradient\"\nscene = \"gradient.png\"\n\
                    target = { col = 17, row = 7 }\n";
    std::fs::write(dir.join("tasks.toml"), manifest)?;
    println!("wrote {}", dir.join("tasks.toml").display());
    Ok(())
}
