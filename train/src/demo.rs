//! `homnet demo`: the whole pipeline on a fresh clone, with the bundled CC0 photographs and the
//! bundled model: a small test set made with the paper's protocol (640x480 images, 256 px
//! patches, rho 64), the model (resized to its input, offsets scaled back) against the identity
//! and ORB + RANSAC, a report, the bar chart and a few pictures of estimates.

use crate::data::{dataset, load_dir, PairGenerator, Preset};
use crate::error::{Error, Result};
use crate::eval::{self, Score};
use crate::viz::{Canvas, BLUE, GREEN};
use homnet_core::geometry::{a_to_b_from_offsets, patch_corners};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

/// The bundled model the demo runs by default.
pub const DEFAULT_MODEL: &str = crate::bundled::MODEL;

/// What `homnet demo` runs on and where it writes.
pub struct DemoOptions {
    /// Images to cut test pairs from.
    pub images: PathBuf,
    /// Stage 1's weights file.
    pub model: PathBuf,
    /// Later cascade stages after `model` (none: the model alone); scored beside it.
    pub stages: Vec<PathBuf>,
    /// Another cascade scored beside them (the bundled board cascade by default; empty: none).
    pub board: Vec<PathBuf>,
    /// Output directory.
    pub out: PathBuf,
    /// Test pairs.
    pub pairs: usize,
    /// Seed of the test pairs.
    pub seed: u64,
    /// Pictures of estimates drawn.
    pub pictures: usize,
}

impl DemoOptions {
    /// The bundled photographs and model (`crate::bundled`: found from the current directory
    /// or HOMNET_HOME; an error naming the missing one otherwise), 200 pairs into `homnet-demo`.
    pub fn bundled() -> Result<DemoOptions> {
        Ok(DemoOptions {
            images: crate::bundled::find(crate::bundled::IMAGES)?,
            model: crate::bundled::find(crate::bundled::MODEL)?,
            stages: crate::bundled::later_stages(),
            board: crate::bundled::board_stages().unwrap_or_default(),
            out: PathBuf::from("homnet-demo"),
            pairs: 200,
            seed: 0,
            pictures: 4,
        })
    }
}

/// Runs the demo; returns the scores (model, its cascade, the board cascade, orb, identity:
/// those given) and writes `opts.out`.
pub fn run(opts: &DemoOptions, log: &dyn Fn(&str)) -> Result<Vec<Score>> {
    let mut model = crate::predict::load_model(&opts.model)?;
    std::fs::create_dir_all(&opts.out).map_err(|e| Error::io(&opts.out, e))?;
    let preset = Preset::PAPER_TEST;
    let (images, report) = load_dir(std::slice::from_ref(&opts.images), preset.width, preset.height)?;
    log(&format!("{} images from {}", images.len(), shown(&opts.images)));
    if !report.skipped.is_empty() {
        log(&format!("skipped {} unreadable files", report.skipped.len()));
    }
    let gen = PairGenerator::new(Arc::new(images), preset, opts.seed, Default::default())?;
    let test_path = opts.out.join(".demo-test.safetensors");
    let mut extra = BTreeMap::new();
    extra.insert("sources".to_string(), report.loaded.len().to_string());
    dataset::write_dataset(&test_path, &gen, opts.pairs, &extra, &|_| {})?;
    let ds = dataset::read_dataset(&test_path);
    let _ = std::fs::remove_file(&test_path);
    let ds = ds?;
    log(&format!("{} test pairs (paper protocol: 640x480, 256 px patches, rho 64, seed {})", ds.pairs, opts.seed));
    let net = eval::network(&mut model, &ds, 0, &|_| {})?;
    let id = eval::identity(&ds)?;
    let (orb, fallbacks) = eval::orb_baseline(&ds, &|_| {})?;
    let mut scores = vec![net];
    // The pictures show the best bundled method: the cascade when there is one.
    let mut cascade = None;
    if !opts.stages.is_empty() {
        let paths: Vec<PathBuf> = std::iter::once(opts.model.clone()).chain(opts.stages.iter().cloned()).collect();
        let mut c = crate::predict::cascade::Cascade::load(&paths)?;
        scores.push(eval::cascade(&mut c, &ds, 0, &|_| {})?);
        cascade = Some(c);
    }
    let pictured = scores.len() - 1;
    if !opts.board.is_empty() {
        let mut c = crate::predict::cascade::Cascade::load(&opts.board)?;
        scores.push(eval::cascade(&mut c, &ds, 0, &|_| {})?);
    }
    scores.extend([orb, id]);
    let bars: Vec<crate::plot::Bar> = scores.iter().map(|s| (s.name.clone(), s.mace, s.paper_row)).collect();
    crate::plot::plot_mace_bars(
        &bars,
        &opts.out.join("mace.png"),
        &format!("homnet demo: MACE on {} pairs", ds.pairs),
    )?;

    // Pictures: A | B, A's outline mapped into B by the ground truth (blue) and the model (green).
    let p = ds.patch;
    let corners = patch_corners(0.0, 0.0, p as f64);
    let side = model.config.input;
    let mut pictures = Vec::new();
    for k in 0..opts.pictures.min(ds.pairs) {
        let i = k * ds.pairs / opts.pictures.max(1);
        let (a, b) = ds.patches_of(i);
        let to_img = |v: &[u8]| {
            crate::data::GrayImage::new(p, p, v.iter().map(|&x| homnet_core::model::heads::u8_to_unit(x)).collect())
        };
        let (ga, gb) = (to_img(a)?, to_img(b)?);
        let (ra, rb) = (ga.resized(side, side)?, gb.resized(side, side)?);
        let pred = match &cascade {
            Some(c) => crate::predict::cascade::predict_stages(&c.stages, &ra.data, &rb.data, 1, &c.passes(0))?,
            None => crate::predict::cascade::predict_stages(std::slice::from_ref(&model), &ra.data, &rb.data, 1, &[0])?,
        };
        let scale = p as f64 / side as f64;
        let est = a_to_b_from_offsets(&corners, &pred[0].map(|v| v as f64 * scale))?;
        let truth = a_to_b_from_offsets(&corners, &ds.offsets_of(i).map(|v| v as f64))?;
        let mut c = Canvas::side_by_side(&[&ga, &gb], 12);
        for (h, color) in [(&truth, BLUE), (&est, GREEN)] {
            let q = corners.map(|pt| h.apply(pt).unwrap_or([f64::NAN; 2]));
            c.quad(&q, (p + 12) as f64, color);
        }
        let name = format!("pair-{}.png", k + 1);
        c.save_png(&opts.out.join(&name))?;
        pictures.push((name, i, net_error(&scores[pictured], i)));
    }

    let mut md = String::new();
    md.push_str("# homnet demo\n\n");
    md.push_str(&format!(
        "Model `{}`{}; {} test pairs from the {} images in `{}` (paper protocol: images resized to 640x480, \
         256 px patches, corners perturbed by up to 64 px, seed {}); the network sees each pair resized to \
         {side}x{side} and its offsets are scaled by {}.\n\n",
        shown(&opts.model),
        if opts.stages.is_empty() {
            String::new()
        } else {
            format!(
                " (and the cascade with `{}` after it)",
                opts.stages.iter().map(|s| shown(s)).collect::<Vec<_>>().join("`, `")
            )
        },
        ds.pairs,
        gen_sources(&ds),
        shown(&opts.images),
        opts.seed,
        p / side
    ));
    if !opts.board.is_empty() {
        md.push_str(&format!(
            "Also scored: the board cascade `{}` (int8, what the Cortex-M7 profile runs; docs/embedded.md).\n\n",
            opts.board.iter().map(|s| shown(s)).collect::<Vec<_>>().join("`, `")
        ));
    }
    md.push_str("| method | MACE (px) | median | p90 | ms/pair | the paper's MACE |\n|---|---:|---:|---:|---:|---:|\n");
    for s in &scores {
        let paper = s
            .paper_row
            .and_then(|r| crate::plot::PAPER_MACE.iter().find(|(n, _)| *n == r))
            .map(|(_, v)| format!("{v}"));
        md.push_str(&format!(
            "| {} | {:.2} | {:.2} | {:.2} | {:.2} | {} |\n",
            s.name,
            s.mace,
            s.median,
            s.p90,
            s.ms_per_pair,
            paper.unwrap_or_default()
        ));
    }
    md.push_str(&format!(
        "\nORB + RANSAC found no homography on {fallbacks} pairs (the identity was used there). The paper's \
         figures are on MS-COCO; these 8 images are textures and photographs, so the numbers are a smoke \
         test of the pipeline, not a benchmark (docs/eval.md has the 5,000-pair BSDS500 figures).\n\n![MACE](mace.png)\n\n"
    ));
    md.push_str(&format!(
        "Pictures: patch A | patch B; A's outline mapped into B by the ground truth (blue) and by `{}` (green).\n\n",
        scores[pictured].name
    ));
    for (name, i, e) in &pictures {
        md.push_str(&format!("- pair {i}: corner error {e:.1} px  \n  ![{name}]({name})\n"));
    }
    md.push_str(&real_pairs_section(opts, log)?);
    let path = opts.out.join("report.md");
    crate::atomic::write_atomically(&path, |w, p| {
        use std::io::Write;
        w.write_all(md.as_bytes()).map_err(|e| Error::io(p, e))
    })?;
    Ok(scores)
}

/// The default real-pair estimator on each bundled photograph against a moved copy of itself
/// changed in tone (`data::moved_pairs::moved_copy`: rotation, zoom, perspective, gain, gamma,
/// noise; the truth known), beside the paper's ORB + RANSAC, with a picture of the first pair.
/// Skipped, with a line saying why, when the estimator's models are not found.
fn real_pairs_section(opts: &DemoOptions, log: &dyn Fn(&str)) -> Result<String> {
    use crate::eval::real_pairs::{PairMethod, PaperOrb};
    let aligner = match crate::align::Aligner::bundled() {
        Ok(a) => a,
        Err(e) => {
            return Ok(format!("\n## Real pairs\n\nSkipped: the default estimator's models were not found ({e}).\n"))
        }
    };
    let files = crate::data::scan_dir(&opts.images)?;
    let mut md = String::from(
        "\n## Real pairs: the default estimator\n\nEach photograph against a copy of itself moved by a random \
         homography (rotation up to 20 degrees, zoom 0.8-1.25, a shift, a perspective tilt) and changed in tone \
         (gain 0.5-1.5, gamma 0.6-1.6, noise), at full resolution; the corner error is at the image's corners. \
         `homnet estimate A B` and `homnet align A B --out DIR` run the same estimator on two photographs of \
         your own (docs/real-pairs.md).\n\n| photograph | homnet (px) | route | trusted | ORB + RANSAC, the paper's (px) |\n|---|---:|---|---|---:|\n",
    );
    let (mut sum, mut sum_orb, mut within1, mut n) = (0.0, 0.0, 0, 0);
    for (k, f) in files.iter().enumerate() {
        let a = crate::data::load_image(f)?;
        let (b, truth) = crate::data::moved_pairs::moved_copy(&a, opts.seed.wrapping_add(k as u64))?;
        let al = aligner.estimate(&a, &b)?;
        let e = crate::truth::corner_error(&al.a_to_b, &truth, a.width, a.height).unwrap_or(f64::INFINITY);
        let orb = PaperOrb.estimate(&a, &b)?[0].0;
        let eo =
            orb.and_then(|h| crate::truth::corner_error(&h, &truth, a.width, a.height).ok()).unwrap_or(f64::INFINITY);
        let name = crate::provenance::file_name(f);
        md.push_str(&format!(
            "| {name} | {e:.2} | {} | {} | {eo:.2} |\n",
            al.route.name(),
            if al.trusted { "yes" } else { "no" }
        ));
        if k == 0 {
            crate::align::pictures::overlay(&a, &b, &al.a_to_b, &opts.out.join("real-pair.png"))?;
        }
        sum += e;
        sum_orb += eo;
        within1 += (e <= 1.0) as usize;
        n += 1;
    }
    log(&format!(
        "default estimator on {n} moved photographs: mean corner error {:.2} px, {within1} within 1 px",
        sum / n.max(1) as f64
    ));
    md.push_str(&format!(
        "| **mean** | **{:.2}** | | {within1} of {n} within 1 px | {:.2} |\n\nThe first pair as aligned: B in green, A warped into B's frame by the estimate in \
         magenta; grey where they agree (a misalignment shows as coloured fringes).\n\n![real pair](real-pair.png)\n",
        sum / n.max(1) as f64,
        sum_orb / n.max(1) as f64
    ));
    Ok(md)
}

fn net_error(s: &Score, i: usize) -> f64 {
    s.errors.get(i).copied().unwrap_or(f64::NAN)
}

fn gen_sources(ds: &dataset::Dataset) -> String {
    ds.metadata.get("sources").cloned().unwrap_or_else(|| "?".into())
}

/// A path as the report shows it: relative to the working directory when it lies under it (so a
/// report made in a checkout names `models/...`, not the machine's absolute path), else as given.
fn shown(path: &std::path::Path) -> String {
    let cwd = std::env::current_dir().unwrap_or_default();
    path.strip_prefix(&cwd).unwrap_or(path).display().to_string()
}

#[cfg(test)]
mod tests {
    use super::shown;

    #[test]
    fn report_paths_under_the_working_directory_are_relative() {
        let cwd = std::env::current_dir().unwrap();
        assert_eq!(
            shown(&cwd.join("models").join("m.safetensors")),
            format!("models{}m.safetensors", std::path::MAIN_SEPARATOR)
        );
        let outside = std::path::Path::new("/nowhere-near/m.safetensors");
        assert_eq!(shown(outside), "/nowhere-near/m.safetensors");
    }
}
