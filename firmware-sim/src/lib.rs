//! # homnet-firmware-sim
//!
//! The forward path as a bare-metal program for real embedded targets (Cortex-M7, Cortex-A53),
//! run under QEMU with a fixed memory budget. Until the int8 engine lands this crate is a shell:
//! it proves that `homnet-core` without default features links into a `no_std` crate (built for
//! `thumbv7em-none-eabihf` by `.ci/run`), and `probe/` holds the host-side no_std probe binary.

#![no_std]

pub use homnet_core as core_engine;
