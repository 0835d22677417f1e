//! The simulated world the vehicles live in, below the paper's model: the frames of the
//! horizontal plane ([`frames`]), the communication graph and Assumption 2 ([`topology`], §2.1),
//! the acoustic channel between neighbours ([`channel`], decision B13), or one shared medium
//! for all ([`medium`], [`modem`], [`acoustics`]: B29), the water and the
//! sensors ([`environment`], B14), and the only source of randomness ([`random`]: draws keyed
//! by seed, purpose, agent or edge and step, so that no schedule can change them). Nothing
//! here knows a vehicle's dynamics or a controller.

pub mod acoustics;
pub mod channel;
pub mod environment;
pub mod frames;
pub mod medium;
pub mod modem;
pub mod random;
pub mod topology;
