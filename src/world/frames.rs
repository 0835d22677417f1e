//! The frames of the horizontal plane (model-decisions §1): the earth-fixed frame is Fossen's
//! NED (x north, y east, z down), η = (x, y, ψ) lives in it; ν = (u, v, r) lives in the
//! vehicle's body frame. [`rotation`] R(ψ) takes body-frame vectors to the earth frame: the
//! plant's kinematics η̇ = R(ψ)ν, the controller's J (the paper prints Jᵀ, §1) and the
//! current's body-frame velocity R(ψ)ᵀV_c all use it.

use crate::Mat3;

/// R(ψ), the body-to-earth rotation (Fossen; model-decisions §1). The controller's J is the
/// same matrix.
pub fn rotation(psi: f64) -> Mat3 {
    let (s, c) = libm::sincos(psi);
    Mat3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}
