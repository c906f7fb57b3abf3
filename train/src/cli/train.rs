//! `homnet train` (with its progress bar and Ctrl-C handling) and `homnet plot`.

use super::{load_images, progress_bar, thread_pool, TrainArgs};
use crate::data::{dataset, Preset};
use crate::error::{Error, Result};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// `homnet train`: builds the configuration from the flags, then runs (or resumes) the trainer
/// with a progress bar; Ctrl-C saves a checkpoint after the current iteration.
pub fn train(a: &TrainArgs) -> Result<()> {
    let job = super::ranks::join()?;
    if job.as_ref().is_some_and(|j| j.world.rank() != 0) {
        super::QUIET.store(true, std::sync::atomic::Ordering::Relaxed);
    }
    match (train_on(a, job.as_ref()), &job) {
        (Err(e), Some(job)) => job.fail(&e),
        (r, _) => r,
    }
}

fn train_on(a: &TrainArgs, job: Option<&super::ranks::Job>) -> Result<()> {
    use crate::trainer::{Head, OptimizerKind, TrainConfig, Trainer};
    let quiet = super::quiet();
    let optimizer = match a.optimizer.as_str() {
        "sgd" => OptimizerKind::Sgd,
        "adam" => OptimizerKind::Adam { beta1: a.beta1, beta2: a.beta2, eps: a.eps },
        other => return Err(Error::Usage(format!("unknown optimizer '{other}' (sgd, adam)"))),
    };
    let head = match a.head.as_str() {
        "regression" => Head::Regression,
        "classification" => Head::Classification { bins: a.bins },
        other => return Err(Error::Usage(format!("unknown head '{other}' (regression, classification)"))),
    };
    let mut net = homnet_core::model::NetConfig::by_name(&a.preset)?;
    if let Head::Classification { bins } = head {
        net = net.with_classification_head(bins);
    }
    if !a.convs.is_empty() {
        if a.convs.len() != net.convs.len() {
            return Err(Error::Usage(format!(
                "--convs names {} layers; preset '{}' has {} (its pools follow layers {:?})",
                a.convs.len(),
                a.preset,
                net.convs.len(),
                &net.pool_after[..]
            )));
        }
        net.convs = homnet_core::model::config::Widths::of(&a.convs);
    }
    if let Some(fc) = a.fc {
        net.fc = fc;
    }
    net.validate()?;
    if let Some(p) = a.dropout {
        homnet_core::ops::dropout::check_p(p)?;
        net.dropout = p;
    }
    let cfg = TrainConfig {
        net,
        head,
        data: Preset { rho: a.rho, ..Preset::PAPER_TRAIN },
        augment: a.augment.build(),
        batch: a.batch,
        optimizer,
        target_scale: a.target_scale,
        lr: a.lr,
        momentum: a.momentum,
        weight_decay: a.weight_decay,
        lr_step: a.lr_step,
        lr_gamma: a.lr_gamma,
        cosine: a.cosine,
        warmup: a.warmup,
        lr_floor: a.lr_floor,
        symmetry_augment: a.symmetry_augment,
        iterations: a.iterations,
        seed: a.seed,
        checkpoint_every: a.checkpoint_every,
        keep_checkpoints: a.keep,
        val_every: a.val_every,
        val_pairs: a.val_pairs,
        init_from: a.init_from.clone(),
        stage_of: a.stage_of.clone(),
        residual_pairs: a.residual_pairs,
        clip_residuals: a.clip_residuals,
        teacher: a.teacher.clone(),
        distill_weight: a.distill_weight.unwrap_or(0.5),
        teacher_source: None,
        stage_source: None,
        init_source: None,
        ranks: job.map_or(1, |j| j.world.size()),
        local_bn: a.local_bn,
    };
    if a.distill_weight.is_some() && a.teacher.is_empty() {
        return Err(Error::Usage("--distill-weight weighs a teacher's offsets: give --teacher too".into()));
    }
    if a.local_bn && job.is_none() {
        return Err(Error::Usage("--local-bn applies to runs under mpirun with 2 or more ranks".into()));
    }
    cfg.validate()?;
    let (imgs, report) = load_images(&a.images, &cfg.data)?;
    let val = if a.val_images.is_empty() { None } else { Some(load_images(&a.val_images, &cfg.data)?.0) };
    let mut provenance = BTreeMap::new();
    provenance.insert("train_images".to_string(), report.loaded.len().to_string());
    provenance.insert("train_source_hash".to_string(), dataset::source_hash(&report.loaded));
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || {
            eprintln!("\nhomnet: interrupt: saving a checkpoint after the current iteration");
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
        })
        .map_err(|e| Error::Config(format!("cannot install the Ctrl-C handler: {e}")))?;
    }
    thread_pool(a.threads)?.install(|| {
        let mut trainer = match job {
            Some(j) => Trainer::new_parallel(cfg.clone(), imgs, val, &a.out, a.resume, j.world.clone())?,
            None => Trainer::new(cfg.clone(), imgs, val, &a.out, a.resume)?,
        };
        if trainer.iteration() > 0 && !quiet {
            eprintln!("homnet: resuming at iteration {}", trainer.iteration());
        }
        if trainer.log_lines_dropped() > 0 && !quiet {
            eprintln!(
                "homnet: dropped {} lines of metrics.jsonl after iteration {} (those iterations run again, to the same bits)",
                trainer.log_lines_dropped(),
                trainer.iteration()
            );
        }
        let bar = match quiet {
            false => progress_bar(cfg.iterations, "{spinner} [{bar:30}] {pos}/{len} it  {msg}  ETA {eta}"),
            true => indicatif::ProgressBar::hidden(),
        };
        bar.set_position(trainer.iteration());
        let start = std::time::Instant::now();
        let first = trainer.iteration();
        let mut val_text = String::new();
        let outcome = trainer.run(&stop, &provenance, &mut |it, loss, lr, val| {
            if let Some(v) = val {
                val_text = format!("  val MACE {v:.2} px");
            }
            let sps = (it - first) as f64 * cfg.batch as f64 / start.elapsed().as_secs_f64();
            bar.set_position(it);
            bar.set_message(format!("loss {loss:.4}  lr {lr:.2e}  {sps:.1} samples/s{val_text}"));
        })?;
        bar.finish_and_clear();
        if let Some(j) = job.filter(|_| !quiet) {
            let x = trainer.exchange();
            eprintln!(
                "homnet: {} ranks; exchanged {:.1} MB per step per rank, {:.1} ms per step ({:.1}% of the run)",
                j.world.size(),
                x.bytes as f64 / x.steps.max(1) as f64 / 1e6,
                x.seconds / x.steps.max(1) as f64 * 1e3,
                100.0 * x.seconds / start.elapsed().as_secs_f64()
            );
        }
        match outcome.weights {
            _ if quiet => {}
            Some(w) => eprintln!("homnet: trained {} iterations; weights in {}", outcome.iteration, w.display()),
            None => eprintln!(
                "homnet: stopped at iteration {}; checkpoint saved in {} (continue with --resume)",
                outcome.iteration,
                a.out.display()
            ),
        }
        Ok(())
    })
}

/// `homnet plot`: a run's training curve from its metrics.jsonl (default: RUN/training.png).
pub fn plot(run: &Path, out: Option<PathBuf>) -> Result<()> {
    let out = out.unwrap_or_else(|| run.join("training.png"));
    crate::plot::plot_training_curve(&run.join("metrics.jsonl"), &out, "HomographyNet training")?;
    eprintln!("homnet: wrote {}", out.display());
    Ok(())
}
