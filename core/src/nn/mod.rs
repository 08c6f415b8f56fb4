//! Fixed-size networks: const-generic layers, activations, parameter traversal, Adam, and
//! the two CFlowNet networks built from them.
//!
//! Everything is generic over the scalar ([`Float`](crate::math::Float)): the device and the
//! trainer use `f32`, the gradient tests run the same code in `f64` against finite
//! differences. Values are plain structs of arrays (row-major weights `[[T; IN]; OUT]`), so
//! a gradient is simply a second value of the same type, and Adam's moments are two more.
//! All methods work in place on `&mut` references, so large host networks can live in a
//! `Box` without ever being built on the stack.
//!
//! The layers' products run on register-blocked kernels (`matvec`: several rows and samples
//! per loaded value, for the Cortex-M4F), bit-identical to one [`dot`] or [`axpy`] per row
//! and sample; the `_many` methods take a block of samples at once.

mod act;
mod adam;
mod dense;
mod flow_net;
mod matvec;
mod params;
mod retrieval_net;
mod vector;

pub use act::{relu, relu_backward, relu1};
pub use adam::{Adam, AdamConfig, AdamError, AdamReport};
pub use dense::{Dense, SplitDense};
pub use flow_net::{FlowNet, FlowTrace};
pub use matvec::BLOCK_SAMPLES;
pub use params::Params;
pub use retrieval_net::{RetrievalNet, RetrievalTrace};
pub use vector::{axpy, dot, unit};
