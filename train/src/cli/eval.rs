//! `homnet eval` (a fixed test set, networks, cascades and baselines), `homnet eval-pairs` (real
//! pairs with ground truth) and `homnet table`.

use super::{progress_bar, write_file};
use crate::data::dataset;
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// `homnet eval`: networks, cascades and baselines on one fixed test set, printed and optionally
/// written as JSON (with the command and the files' checksums) and as a bar chart.
#[allow(clippy::too_many_arguments)]
pub fn eval(
    models: &[PathBuf],
    cascades: &[Vec<PathBuf>],
    test: &std::path::Path,
    baselines: &[String],
    json: Option<&std::path::Path>,
    plot: Option<&std::path::Path>,
    refine: usize,
    symmetries: usize,
) -> Result<()> {
    use crate::eval;
    crate::symmetry::Variant::first(symmetries).map_err(|e| Error::Usage(format!("--symmetries: {e}")))?;
    for b in baselines {
        if !["identity", "orb"].contains(&b.as_str()) {
            return Err(Error::Usage(format!("unknown baseline '{b}' (identity, orb)")));
        }
    }
    if models.is_empty() && cascades.is_empty() && baselines.is_empty() {
        return Err(Error::Usage("nothing to evaluate: give --model, --cascade and/or --baselines".into()));
    }
    let ds = dataset::read_dataset(test)?;
    let mut loaded = Vec::new();
    for m in models {
        loaded.push(crate::predict::load_model(m)?);
    }
    let bar = |what: &str| {
        progress_bar(ds.pairs as u64, &format!("{{spinner}} {what} [{{bar:30}}] {{pos}}/{{len}} pairs, ETA {{eta}}"))
    };
    let mut methods = Vec::new();
    for m in &mut loaded {
        let b = bar("network");
        let s = eval::network(m, &ds, 0, &|n| b.set_position(n as u64))?;
        b.finish_and_clear();
        methods.push(s);
        if refine > 0 {
            let b = bar("network + refinement");
            let s = eval::network(m, &ds, refine, &|n| b.set_position(n as u64))?;
            b.finish_and_clear();
            methods.push(s);
        }
        if symmetries > 1 {
            let b = bar("network, symmetry variants");
            let name = m.name();
            let s =
                eval::averaged(std::slice::from_mut(m), &[0], &name, &ds, symmetries, &|n| b.set_position(n as u64))?;
            b.finish_and_clear();
            methods.push(s);
        }
    }
    for paths in cascades {
        let mut c = crate::predict::cascade::Cascade::load(paths)?;
        for extra in if refine > 0 { vec![0, refine] } else { vec![0] } {
            let b = bar("cascade");
            let s = eval::cascade(&mut c, &ds, extra, &|n| b.set_position(n as u64))?;
            b.finish_and_clear();
            methods.push(s);
        }
        if symmetries > 1 {
            let b = bar("cascade, symmetry variants");
            let (name, passes) = (c.name(), c.passes(0));
            let s = eval::averaged(&mut c.stages, &passes, &name, &ds, symmetries, &|n| b.set_position(n as u64))?;
            b.finish_and_clear();
            methods.push(s);
        }
    }
    for name in baselines {
        match name.as_str() {
            "identity" => methods.push(eval::identity(&ds)?),
            _ => {
                let b = bar("ORB + RANSAC");
                let (s, fallbacks) = eval::orb_baseline(&ds, &|n| b.set_position(n as u64))?;
                b.finish_and_clear();
                eprintln!(
                    "homnet: ORB + RANSAC found no homography on {fallbacks} of {} pairs (identity used)",
                    ds.pairs
                );
                methods.push(s);
            }
        }
    }
    println!("{} pairs from {}", ds.pairs, test.display());
    print_scores(&methods);
    if let Some(path) = json {
        let prov = crate::provenance::describe;
        let mut files = Vec::new();
        for m in models {
            files.push(prov(std::slice::from_ref(m))?);
        }
        for c in cascades {
            files.push(prov(c)?);
        }
        let v = serde_json::json!({
            "command": std::env::args().skip(1).collect::<Vec<_>>().join(" "),
            "test": crate::provenance::file_name(test),
            "models": files,
            "pairs": ds.pairs,
            "methods": methods.iter().map(|s| serde_json::json!({"name": s.name, "paper_row": s.paper_row, "mace": s.mace, "median": s.median, "p90": s.p90, "ms_per_pair": s.ms_per_pair})).collect::<Vec<_>>(),
        });
        let text = serde_json::to_string_pretty(&v).expect("JSON");
        write_file(path, text.as_bytes())?;
    }
    if let Some(path) = plot {
        let bars: Vec<crate::plot::Bar> = methods.iter().map(|s| (s.name.clone(), s.mace, s.paper_row)).collect();
        let title =
            format!("MACE on {} test pairs ({})", ds.pairs, test.file_name().and_then(|f| f.to_str()).unwrap_or(""));
        crate::plot::plot_mace_bars(&bars, path, &title)?;
        eprintln!("homnet: wrote {}", path.display());
    }
    Ok(())
}

/// The default estimator as rows of `eval-pairs`: its choice (`homnet`), its classical route
/// alone (`features`) and refined by the network (`features+refine`), from the same run.
struct DefaultRows<'a>(&'a crate::align::Aligner);

impl crate::eval::real_pairs::PairMethod for DefaultRows<'_> {
    fn names(&self) -> Vec<String> {
        ["homnet", "features", "features+refine"].map(String::from).to_vec()
    }
    fn estimate(
        &self,
        a: &crate::data::GrayImage,
        b: &crate::data::GrayImage,
    ) -> Result<Vec<crate::eval::real_pairs::Answer>> {
        use crate::align::Route;
        let al = self.0.estimate(a, b)?;
        let route = |r: Route| al.candidates.iter().find(|c| c.route == r).map(|c| c.a_to_b);
        let classical = route(Route::Classical);
        Ok(vec![
            (Some(al.a_to_b), Some(al.trusted)),
            (classical, None),
            (route(Route::ClassicalRefined).or(classical), None),
        ])
    }
}

/// Each detector of the default estimator's classical route alone, as rows of `eval-pairs`:
/// real-pair ORB (`orb-real`) and the blobs (`dog-real`).
struct DetectorRows<'a>(&'a crate::align::Aligner);

impl crate::eval::real_pairs::PairMethod for DetectorRows<'_> {
    fn names(&self) -> Vec<String> {
        vec!["orb-real".into(), "dog-real".into()]
    }
    fn estimate(
        &self,
        a: &crate::data::GrayImage,
        b: &crate::data::GrayImage,
    ) -> Result<Vec<crate::eval::real_pairs::Answer>> {
        use crate::align::features::FeatureParams;
        // One detector gives one fit.
        let alone =
            |p: FeatureParams| (self.0.classical_with(a, b, &p).ok().and_then(|f| f.first().map(|f| f.a_to_b)), None);
        Ok(vec![alone(FeatureParams::orb_only()), alone(FeatureParams::dog_only())])
    }
}

/// What `homnet eval-pairs` scores.
pub struct EvalPairsArgs<'a> {
    /// Single networks (the paper's way: whole images resized).
    pub models: &'a [PathBuf],
    /// Cascades, each a list of stage files.
    pub cascades: &'a [Vec<PathBuf>],
    /// The scene folder(s).
    pub dir: &'a Path,
    /// Baselines beyond the identity: orb (the paper's settings), detectors (each of the default
    /// estimator's feature detectors alone: orb-real, dog-real).
    pub baselines: &'a [String],
    /// The default estimator's refiner (None: the bundled one).
    pub refiner: Option<&'a Path>,
    /// Leave the default estimator out.
    pub no_default: bool,
    /// JSON output.
    pub json: Option<&'a Path>,
}

/// `homnet eval-pairs`: real pairs with ground truth (Oxford layout): the default estimator
/// (its choice and its classical route with and without the network), networks, cascades and
/// baselines, per pair, per scene and over all, with time per pair.
pub fn eval_pairs(args: &EvalPairsArgs) -> Result<()> {
    use crate::eval::real_pairs::{self, Identity, Network, PairMethod, PaperOrb};
    for b in args.baselines {
        if b != "orb" && b != "detectors" && b != "identity" {
            return Err(Error::Usage(format!(
                "unknown baseline '{b}' (orb, detectors; the identity is always scored)"
            )));
        }
    }
    let pairs = real_pairs::find_pairs(args.dir)?;
    let aligner = if args.no_default { None } else { Some(crate::align::Aligner::bundled_with(args.refiner)?) };
    let models: Vec<crate::predict::Model> =
        args.models.iter().map(|m| crate::predict::load_model(m)).collect::<Result<_>>()?;
    let cascades: Vec<crate::predict::Cascade> =
        args.cascades.iter().map(|c| crate::predict::Cascade::load(c)).collect::<Result<_>>()?;
    let mut methods: Vec<Box<dyn PairMethod + '_>> = Vec::new();
    if let Some(al) = &aligner {
        methods.push(Box::new(DefaultRows(al)));
    }
    for m in &models {
        methods.push(Box::new(Network { stages: std::slice::from_ref(m), name: m.name() }));
    }
    for c in &cascades {
        methods.push(Box::new(Network { stages: &c.stages, name: c.name() }));
    }
    methods.push(Box::new(Identity));
    if args.baselines.iter().any(|b| b == "orb") {
        methods.push(Box::new(PaperOrb));
    }
    if let (Some(al), true) = (&aligner, args.baselines.iter().any(|b| b == "detectors")) {
        methods.push(Box::new(DetectorRows(al)));
    }
    let refs: Vec<&dyn PairMethod> = methods.iter().map(|m| m.as_ref()).collect();
    let bar = progress_bar(pairs.len() as u64, "{spinner} real pairs [{bar:30}] {pos}/{len}, ETA {eta}");
    let scores = real_pairs::evaluate(&pairs, &refs, &|k| bar.set_position(k as u64))?;
    bar.finish_and_clear();
    let w = scores.iter().map(|s| s.name.len()).max().unwrap_or(8).max(10);
    let head = |label: &str| {
        print!("{label:<24}");
        for s in &scores {
            print!(" {:>w$}", s.name);
        }
        println!();
    };
    head("pair");
    for (i, p) in pairs.iter().enumerate() {
        print!("{:<24}", format!("{} 1-{}", p.scene, p.n));
        for s in &scores {
            print!(" {:>w$.2}", s.pairs[i].error);
        }
        println!();
    }
    println!();
    head("scene (pairs): mean / <=3px");
    for (scene, n, per) in real_pairs::per_scene(&scores) {
        print!("{:<24}", format!("{scene} ({n})"));
        for (mean, c3) in per {
            print!(" {:>w$}", format!("{mean:.1} / {:.0}%", 100.0 * c3));
        }
        println!();
    }
    println!();
    head("all pairs");
    print!("{:<24}", "mean corner error (px)");
    for s in &scores {
        print!(" {:>w$.2}", s.mean);
    }
    println!();
    for (k, t) in real_pairs::THRESHOLDS.iter().enumerate() {
        print!("{:<24}", format!("correct at {t} px"));
        for s in &scores {
            print!(" {:>w$}", format!("{:.1}%", 100.0 * s.correct[k]));
        }
        println!();
    }
    print!("{:<24}", "ms per pair");
    for s in &scores {
        print!(" {:>w$.1}", s.ms_per_pair);
    }
    println!();
    if let Some(path) = args.json {
        let v = serde_json::json!({
            "command": std::env::args().skip(1).collect::<Vec<_>>().join(" "),
            "dir": args.dir.display().to_string(),
            "pairs": pairs.len(),
            "methods": scores.iter().map(|s| serde_json::json!({
                "name": s.name, "mean_corner_error": s.mean, "ms_per_pair": s.ms_per_pair,
                "correct_1px": s.correct[0], "correct_3px": s.correct[1], "correct_5px": s.correct[2],
                "per_pair": s.pairs.iter().map(|p| serde_json::json!({"scene": p.scene, "n": p.n, "corner_error": p.error, "trusted": p.trusted})).collect::<Vec<_>>(),
            })).collect::<Vec<_>>(),
        });
        let text = serde_json::to_string_pretty(&v).expect("JSON");
        write_file(path, text.as_bytes())?;
    }
    Ok(())
}

/// `homnet table`: the markdown results table of an `eval --json` file.
pub fn table(eval: &Path) -> Result<()> {
    print!("{}", crate::eval::results_table(eval)?);
    Ok(())
}

/// The console table of scores (`eval`, `demo`).
pub fn print_scores(scores: &[crate::eval::Score]) {
    let w = scores.iter().map(|s| s.name.len()).max().unwrap_or(0).max(24);
    println!("{:<w$} {:>10} {:>10} {:>10} {:>12}", "method", "MACE (px)", "median", "p90", "ms/pair");
    for s in scores {
        println!("{:<w$} {:>10.2} {:>10.2} {:>10.2} {:>12.2}", s.name, s.mace, s.median, s.p90, s.ms_per_pair);
    }
}
