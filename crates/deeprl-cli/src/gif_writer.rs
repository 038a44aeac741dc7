//! Writing `RgbFrame`s to an animated GIF (atomically: temp file, then rename).

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use anyhow::{Context, Result, bail};
use deeprl_core::RgbFrame;

/// Writes `frames` as a looping GIF at `fps` frames per second.
pub fn write_gif(path: &Path, frames: &[RgbFrame], fps: u32) -> Result<()> {
    let Some(first) = frames.first() else { bail!("no frames to write to {}", path.display()) };
    let (w, h) = (u16::try_from(first.width)?, u16::try_from(first.height)?);
    let tmp = path.with_extension("gif.tmp");
    {
        let file = File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        let mut enc =
            gif::Encoder::new(BufWriter::new(file), w, h, &[]).with_context(|| format!("writing {}", tmp.display()))?;
        enc.set_repeat(gif::Repeat::Infinite)?;
        // GIF delays are in hundredths of a second.
        let delay = (100 / fps.max(1)).max(2) as u16;
        for frame in frames {
            if frame.width != first.width || frame.height != first.height {
                bail!("frames differ in size ({}x{} vs {}x{})", frame.width, frame.height, first.width, first.height);
            }
            let mut f = gif::Frame::from_rgb_speed(w, h, &frame.pixels, 10);
            f.delay = delay;
            enc.write_frame(&f).with_context(|| format!("writing {}", tmp.display()))?;
        }
    }
    std::fs::rename(&tmp, path).with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))?;
    Ok(())
}
