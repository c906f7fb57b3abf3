//! Which processes `homnet train` runs on: this one alone, or every rank of the MPI job it was
//! started in (`mpirun -np N homnet train ...`, with the `mpi` feature).

use crate::collective::Collective;
use crate::error::{Error, Result};
use std::sync::Arc;

/// The ranks of an MPI job of two or more processes, seen from this one.
pub struct Job {
    /// The collective the trainer uses.
    pub world: Arc<dyn Collective>,
    #[cfg(feature = "mpi")]
    mpi: Arc<crate::collective::mpi::MpiWorld>,
    // Finalises MPI when dropped: kept to the end of the run.
    #[cfg(feature = "mpi")]
    _universe: mpi::environment::Universe,
}

impl Job {
    /// Prints the error naming this rank and ends the whole job (the other ranks would wait
    /// for this one forever otherwise); rank 0's last checkpoint stays the last good state.
    pub fn fail(&self, e: &Error) -> ! {
        eprintln!("homnet: rank {} of {}: error: {e}", self.world.rank(), self.world.size());
        #[cfg(feature = "mpi")]
        self.mpi.abort(1);
        #[cfg(not(feature = "mpi"))]
        std::process::exit(1)
    }
}

/// The number of processes of the MPI job this process was started in, from the launcher's
/// environment (Open MPI's, MPICH's or PMIx's variables); None outside a launcher.
pub fn launched_size() -> Option<usize> {
    ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_SIZE"].iter().find_map(|k| std::env::var(k).ok()?.parse().ok())
}

/// The MPI job of two or more ranks this process belongs to; None when it runs alone
/// (no launcher, or `mpirun -np 1`), which trains exactly as without MPI.
pub fn join() -> Result<Option<Job>> {
    match launched_size() {
        None | Some(0) | Some(1) => Ok(None),
        Some(n) => connect(n),
    }
}

#[cfg(feature = "mpi")]
fn connect(n: usize) -> Result<Option<Job>> {
    let universe = mpi::initialize().ok_or_else(|| Error::Config("MPI was already initialised".into()))?;
    let mpi = Arc::new(crate::collective::mpi::MpiWorld::new(&universe));
    if mpi.size() != n {
        return Err(Error::Config(format!("the launcher says {n} ranks, MPI's world has {}", mpi.size())));
    }
    Ok(Some(Job { world: mpi.clone(), mpi, _universe: universe }))
}

#[cfg(not(feature = "mpi"))]
fn connect(n: usize) -> Result<Option<Job>> {
    Err(Error::Config(format!(
        "started as one of {n} MPI ranks, but this homnet was built without MPI: \
         build it with `cargo build --release -p homnet-train --features mpi` (docs/distributed.md)"
    )))
}
