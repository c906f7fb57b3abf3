//! The handle of a node on the tape, shared by the tape and the gradients it returns.

/// A node on the tape (an index; only meaningful for the tape that made it). Nodes are numbered
/// in recording order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Var(pub(crate) usize);

impl Var {
    /// The node's position in recording order.
    pub fn index(self) -> usize {
        self.0
    }
}
