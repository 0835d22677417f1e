//! The builds run on any x86-64 CPU and give the same bits on every CPU and C library
//! (decision B25): a short default run natively; under `qemu-x86_64 -cpu Nehalem` (a CPU
//! without AVX, so the kernels' baseline path and glibc's plain libm), in-process and
//! multi-process with every agent under the emulator too; natively with glibc told to pick
//! its libm's variants without AVX2 and FMA; and with every cap of `SHOAL_ISA`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use shoal_test_support::cli::{iox_args, run_args};
use shoal_test_support::portable::{EMULATED, emulated_script, qemu_here};
use shoal_test_support::{bin, final_sha, root, shm_files, stderr};

/// Simulated seconds of each run: ten steps, a few seconds under the emulator.
const DURATION_S: &str = "0.2";

fn supervisor() -> PathBuf {
    shoal_test_support::supervisor_bin()
}

/// Runs `program ARGS` in the repository root with `env`.
fn run(program: &[&str], args: &[String], env: &[(&str, &str)]) -> Output {
    let mut c = Command::new(program[0]);
    c.args(&program[1..]).args(args).current_dir(root());
    for (k, v) in env {
        c.env(k, v);
    }
    c.output()
        .unwrap_or_else(|e| panic!("{program:?} starts: {e}"))
}

/// The run's `final_state_sha256`, after checking it completed.
fn sha(o: &Output, out: &Path, what: &str) -> String {
    assert!(o.status.success(), "{what}: {}", stderr(o));
    final_sha(out)
}

#[test]
fn a_cpu_without_avx_gives_the_native_bits_in_process_and_multi_process() {
    if !qemu_here("the build") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let sup = supervisor();
    let sup = sup.to_str().unwrap();
    let native_out = dir.path().join("native");
    let native = run(
        &[sup],
        &run_args(&["--in-process"], DURATION_S, &native_out),
        &[],
    );
    let want = sha(&native, &native_out, "native");
    let emulated = [EMULATED[0], EMULATED[1], EMULATED[2], sup];
    let out = dir.path().join("emulated");
    let mut args = run_args(&["--in-process"], DURATION_S, &out);
    args.retain(|a| a != "--quiet"); // the run's line names the kernels it chose
    let o = run(&emulated, &args, &[]);
    assert_eq!(sha(&o, &out, "in-process on Nehalem"), want);
    assert!(
        stderr(&o).contains("; baseline kernels)"),
        "no AVX: the baseline kernels ran: {}",
        stderr(&o)
    );
    // Every process on the emulated CPU: the supervisor and its agents.
    let out = dir.path().join("emulated-mp");
    let script = emulated_script(dir.path(), &bin("agent"));
    let mut extra = iox_args("portable", "mp", dir.path());
    extra.extend(["--agent-bin".into(), script.display().to_string()]);
    extra.extend(["--step-timeout-s".into(), "120".into()]);
    let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
    let o = run(&emulated, &run_args(&extra, DURATION_S, &out), &[]);
    assert_eq!(sha(&o, &out, "multi-process on Nehalem"), want);
    assert_eq!(
        shm_files(&shoal_test_support::cli::iox_prefix("portable", "mp")),
        Vec::<String>::new()
    );
}

#[test]
fn glibc_without_its_fma_variants_and_every_kernel_cap_give_the_same_bits() {
    let dir = tempfile::tempdir().unwrap();
    let sup = supervisor();
    let sup = sup.to_str().unwrap();
    let out = dir.path().join("native");
    let want = sha(
        &run(&[sup], &run_args(&[], DURATION_S, &out), &[]),
        &out,
        "native",
    );
    // glibc picks its libm's variants at load time; these tunables hide AVX2 and FMA from
    // that choice (the kernels still see them), in the supervisor and every agent.
    let out = dir.path().join("tunables");
    let extra = iox_args("portable", "tunables", dir.path());
    let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
    let o = run(
        &[sup],
        &run_args(&extra, DURATION_S, &out),
        &[("GLIBC_TUNABLES", "glibc.cpu.hwcaps=-AVX2,-FMA")],
    );
    assert_eq!(sha(&o, &out, "GLIBC_TUNABLES"), want);
    for isa in ["baseline", "avx2", "avx512"] {
        let out = dir.path().join(isa);
        let mut args = run_args(&["--in-process"], DURATION_S, &out);
        args.retain(|a| a != "--quiet");
        let o = run(&[sup], &args, &[("SHOAL_ISA", isa)]);
        assert_eq!(sha(&o, &out, isa), want, "SHOAL_ISA={isa}");
        // The cap holds, and the CPU's most where it has less (an AMD EPYC has no AVX-512).
        let used = shoal::model::kernels::Isa::supported()
            .min(shoal::model::kernels::Isa::parse(isa).unwrap());
        assert!(
            stderr(&o).contains(&format!("; {} kernels)", used.name())),
            "{isa}: {}",
            stderr(&o)
        );
    }
    let out = dir.path().join("bad");
    let o = run(
        &[sup],
        &run_args(&["--in-process"], DURATION_S, &out),
        &[("SHOAL_ISA", "sse9")],
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("SHOAL_ISA=\"sse9\" names no instruction set"),
        "{}",
        stderr(&o)
    );
    assert!(!out.exists());
}
