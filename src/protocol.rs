//! The wire protocol, from the `roboevi-protocol` crate (`protocol/`): the
//! messages, their framing and the timing both ends keep. It is a no_std
//! crate so that a firmware uses the very code the console does.

pub use roboevi_protocol::*;
