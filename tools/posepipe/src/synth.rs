//! `posepipe synth`: generate the seeded synthetic BOP dataset.

use std::path::PathBuf;
use std::process::ExitCode;

use posepipe_datasets::synth::{generate, SynthParams};

#[derive(clap::Args)]
pub struct Args {
    /// Output folder (BOP layout).
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Viewpoints per object in the train split.
    #[arg(long, default_value_t = 60)]
    pub train_views: usize,
    /// Scenes in the test split.
    #[arg(long, default_value_t = 10)]
    pub test_scenes: usize,
    /// Frames per test scene.
    #[arg(long, default_value_t = 5)]
    pub frames_per_scene: usize,
    /// Noise-free depth on the test split too.
    #[arg(long)]
    pub no_noise: bool,
    /// Test scenes as 30 Hz hand-held camera sequences (the last scene jumps halfway), for
    /// `posepipe eval --track`.
    #[arg(long)]
    pub sequence: bool,
    /// Test scenes whose objects stand against each other (1 to 4 mm apart), as on a crowded
    /// table: for depth proposals that must split touching objects.
    #[arg(long)]
    pub touching: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let t = std::time::Instant::now();
    let s = generate(
        &args.out,
        &SynthParams {
            seed: args.seed,
            train_views: args.train_views,
            test_scenes: args.test_scenes,
            frames_per_scene: args.frames_per_scene,
            noise: !args.no_noise,
            sequence: args.sequence,
            touching: args.touching,
        },
    )?;
    println!(
        "synth: {} objects, {} train and {} test images in {} ({:.1} s)",
        s.objects,
        s.train_images,
        s.test_images,
        args.out.display(),
        t.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}
