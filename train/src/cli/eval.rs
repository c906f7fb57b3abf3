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
        loaded.push(eval::load_model(m)?);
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
        let mut c = crate::cascade::Cascade::load(paths)?;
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
            "methods": methods.iter().map(|s| serde_json::json!({"name": s.name, "mace": s.mace, "median": s.median, "p90": s.p90, "ms_per_pair": s.ms_per_pair})).collect::<Vec<_>>(),
        });
        let text = serde_json::to_string_pretty(&v).expect("JSON");
        write_file(path, text.as_bytes())?;
    }
    if let Some(path) = plot {
        let bars: Vec<(String, f64)> = methods.iter().map(|s| (s.name.clone(), s.mace)).collect();
        let title =
            format!("MACE on {} test pairs ({})", ds.pairs, test.file_name().and_then(|f| f.to_str()).unwrap_or(""));
        crate::plot::plot_mace_bars(&bars, path, &title)?;
        eprintln!("homnet: wrote {}", path.display());
    }
    Ok(())
}

/// `homnet eval-pairs`: real pairs with ground truth (Oxford layout).
pub fn eval_pairs(
    model: Option<&std::path::Path>,
    dir: &std::path::Path,
    baselines: &[String],
    json: Option<&std::path::Path>,
) -> Result<()> {
    use crate::eval::real_pairs;
    for b in baselines {
        if b != "orb" && b != "identity" {
            return Err(Error::Usage(format!("unknown baseline '{b}' (orb)")));
        }
    }
    let pairs = real_pairs::find_pairs(dir)?;
    let mut m = model.map(crate::eval::load_model).transpose()?;
    let scores = real_pairs::evaluate(&pairs, m.as_mut(), baselines.iter().any(|b| b == "orb"))?;
    print!("{:<24}", "pair");
    for s in &scores {
        print!(" {:>14}", s.name);
    }
    println!();
    for (i, p) in pairs.iter().enumerate() {
        print!("{:<24}", format!("{} 1-{}", p.scene, p.n));
        for s in &scores {
            print!(" {:>14.2}", s.pairs[i].error);
        }
        println!();
    }
    print!("{:<24}", "mean corner error (px)");
    for s in &scores {
        print!(" {:>14.2}", s.mean);
    }
    println!();
    for (k, t) in real_pairs::THRESHOLDS.iter().enumerate() {
        print!("{:<24}", format!("correct at {t} px"));
        for s in &scores {
            print!(" {:>13.1}%", 100.0 * s.correct[k]);
        }
        println!();
    }
    if let Some(path) = json {
        let v = serde_json::json!({
            "dir": dir.display().to_string(),
            "pairs": pairs.len(),
            "methods": scores.iter().map(|s| serde_json::json!({
                "name": s.name, "mean_corner_error": s.mean,
                "correct_1px": s.correct[0], "correct_3px": s.correct[1], "correct_5px": s.correct[2],
                "per_pair": s.pairs.iter().map(|p| serde_json::json!({"scene": p.scene, "n": p.n, "corner_error": p.error})).collect::<Vec<_>>(),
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
    println!("{:<40} {:>10} {:>10} {:>10} {:>12}", "method", "MACE (px)", "median", "p90", "ms/pair");
    for s in scores {
        println!("{:<40} {:>10.2} {:>10.2} {:>10.2} {:>12.2}", s.name, s.mace, s.median, s.p90, s.ms_per_pair);
    }
}
