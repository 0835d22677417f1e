//! A control law of one's own (docs/controllers.md, "A law of your own"): backstepping
//! without a network, with an integral, written as a [`Law`] and run through the library's
//! entry point like the built-in kinds.

use std::path::Path;
use std::sync::Arc;

use shoal::Vec3;
use shoal::config::request::Request;
use shoal::model::controller::{BodyErrors, Law, Observation};
use shoal::output::Outputs;
use shoal::output::metrics::Summary;
use shoal::run::{Backend, Run};

/// τ = −K (ė + sat(λe + μξ)), ξ̇ = e while sat does not bind: the velocity error drives τ,
/// the position error and its integral the velocity the law asks for (clamped: a far-off
/// vehicle closes in at `speed` at most, and its integral waits). Its state is ξ.
#[derive(Debug)]
pub struct IntegralBackstepping {
    /// K (N·s/m, N·s/m, N·m·s/rad).
    pub k: [f64; 3],
    /// λ, 1/s.
    pub lambda: f64,
    /// μ, 1/s².
    pub mu: f64,
    /// The largest |λe| (m/s, m/s, rad/s).
    pub speed: f64,
}

impl Law for IntegralBackstepping {
    fn name(&self) -> &str {
        "integral-backstepping"
    }

    fn states(&self) -> usize {
        3
    }

    fn torque(&self, obs: &Observation, xi: &[f64], xi_dot: &mut [f64]) -> Vec3 {
        let b = BodyErrors::of(obs);
        Vec3::from_fn(|i, _| {
            let want = self.lambda * b.e[i] + self.mu * xi[i];
            let pull = want.clamp(-self.speed, self.speed);
            xi_dot[i] = if pull == want { b.e[i] } else { 0.0 };
            -self.k[i] * (b.e_dot[i] + pull)
        })
    }
}

/// The paper's scenario for `duration_s` on the ring under `law`, its files in `out`.
pub fn run(law: Arc<dyn Law>, duration_s: f64, out: &Path) -> anyhow::Result<Summary> {
    let mut request = Request::new("ring:5");
    request.duration_s = Some(duration_s);
    let plan = request.plan()?.with_law(law)?;
    let run = Run::new(plan, Backend::InProcess, Outputs::files(out))?;
    Ok(run.execute(&mut |_| {})?.summary)
}
