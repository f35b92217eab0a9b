//! Whole-system tests: the real `stride` binary, in separate processes.

use stride_e2e::{Scratch, run_stride};

const STRIDE: &str = env!("CARGO_BIN_EXE_stride");

#[test]
fn render_env_gives_the_same_frame_in_separate_processes() {
    let dir = Scratch::new("render");
    let frame = |name: &str, seed: &str| {
        let out = dir.path().join(name);
        let path = out.to_str().expect("utf-8 temp path");
        run_stride(
            STRIDE,
            &[
                "render-env",
                "--seed",
                seed,
                "--steps",
                "120",
                "--hardcore",
                "--out",
                path,
            ],
        );
        std::fs::read(&out).expect("frame written")
    };
    let a = frame("a.png", "5");
    let b = frame("b.png", "5");
    assert_eq!(&a[..8], b"\x89PNG\r\n\x1a\n");
    assert_eq!(a, b, "same seed, same pixels, whatever the process");
    assert_ne!(a, frame("c.png", "6"), "another seed draws another terrain");
}

#[test]
fn help_lists_the_commands() {
    let out = run_stride(STRIDE, &["--help"]);
    let text = String::from_utf8_lossy(&out.stdout);
    for command in [
        "render-env",
        "bench",
        "train",
        "learner",
        "actor",
        "status",
        "train-serial",
    ] {
        assert!(text.contains(command), "--help lacks {command}: {text}");
    }
}
