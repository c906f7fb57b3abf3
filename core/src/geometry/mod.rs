//! Homography geometry, no_std: the 4-point parameterisation, the exact 4-correspondence solve,
//! the normalised DLT for N >= 4 correspondences, bilinear warps and the corner error.
//!
//! Conventions (the whole crate follows them):
//! - Points are (x, y) = (u, v) in pixels; pixel (i, j) has its centre at x = i, y = j.
//! - Corners are in the order top-left, top-right, bottom-right, bottom-left. A square patch of
//!   side P at (x, y) has the corners (x, y), (x+P, y), (x+P, y+P), (x, y+P).
//! - Offsets are (du1, dv1, ..., du4, dv4), corner by corner in that order.
//! - A [`Homography`] is a row-major 3x3 matrix H mapping (x, y, 1) to (x', y', w') and the
//!   point to (x'/w', y'/w'). Functions say in their names which way they map (`a_to_b`).
//!
//! **Direction of the training label.** With the paper's generator (corners c of patch A
//! perturbed to c + d, the image warped by H_BA = inverse(H_AB), patch B cropped at the same
//! window), the content at A-pixel c_i + d_i appears at B-pixel c_i. So
//! `homography_from_4(c, c + d)` maps *B's* pixel coordinates to *A's*
//! ([`b_to_a_from_offsets`]), and the homography that maps A's pixels to B's (what a feature
//! matcher finds, and what `homnet estimate` reports) is its inverse ([`a_to_b_from_offsets`]).

pub mod dlt;
pub mod error;
pub mod four_point;
pub mod homography;
pub mod ransac;
pub mod refine;
pub mod warp;

pub use dlt::{find_homography_dlt, find_homography_least_squares};
pub use error::{corner_errors, mean_corner_error};
pub use four_point::{a_to_b_from_offsets, b_to_a_from_offsets, homography_from_4, offsets_from_b_to_a, patch_corners};
pub use homography::Homography;
pub use ransac::{find_homography_ransac, RansacFit, RansacParams};

/// A point (x, y) in pixels.
pub type Point = [f64; 2];
/// Four corners: top-left, top-right, bottom-right, bottom-left.
pub type Corners = [Point; 4];
/// The 4-point parameterisation: (du1, dv1, ..., du4, dv4).
pub type Offsets = [f64; 8];
