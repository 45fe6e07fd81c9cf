//! What the integration tests share: comparisons with the parity
//! tolerances, the requirements a test needs beyond the repository, and
//! the extract, match, retrieval and training tests' helpers.
pub mod compare;
pub mod extract;
pub mod matching;
pub mod requirements;
pub mod retrieval;
pub mod training;
