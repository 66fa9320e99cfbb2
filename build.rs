//! Records the git revision of the build for table metadata, manifests and
//! `--version`, and a hash of the sources the binary is built from: a sweep
//! resumed by a binary built from other sources (edited but not committed,
//! or outside a git checkout, where the revision is `unknown`) is refused
//! rather than mixed into one folder.
use std::path::{Path, PathBuf};
use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    Command::new("git")
        .args(args)
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
}

/// Rerun when `p` changes; only for files that exist (a missing path would
/// make cargo rerun the script on every build).
fn watch(p: &Path) {
    if p.exists() {
        println!("cargo:rerun-if-changed={}", p.display());
    }
}

/// FNV-1a (64 bit) of `bytes`, continuing from `h`.
fn fnv1a(mut h: u64, bytes: &[u8]) -> u64 {
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The files under `dir`, recursively, in a fixed order.
fn files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return;
    };
    let mut entries: Vec<PathBuf> = rd.flatten().map(|e| e.path()).collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            files(&p, out);
        } else {
            out.push(p);
        }
    }
}

/// A hash of every file the binary is built from (`src/`, the manifest, the
/// lock file and this script): each file's path and bytes, two FNV-1a
/// streams of different bases for 128 bits. Not a cryptographic hash: it
/// tells builds apart, it does not authenticate them.
fn source_hash(root: &Path) -> String {
    let mut list = Vec::new();
    files(&root.join("src"), &mut list);
    for f in ["Cargo.toml", "Cargo.lock", "build.rs"] {
        list.push(root.join(f));
    }
    let (mut a, mut b) = (0xcbf2_9ce4_8422_2325u64, 0x6c62_272e_07bb_0142u64);
    for p in &list {
        let rel = p
            .strip_prefix(root)
            .unwrap_or(p)
            .to_string_lossy()
            .replace('\\', "/");
        let bytes = std::fs::read(p).unwrap_or_default();
        for part in [rel.as_bytes(), &[0u8], &bytes, &[0u8]] {
            a = fnv1a(a, part);
            b = fnv1a(b, part);
        }
    }
    format!("{a:016x}{b:016x}")
}

fn main() {
    let rev = git(&["rev-parse", "HEAD"]).unwrap_or_else(|| "unknown".into());
    println!("cargo:rustc-env=ENSEMBLE_GIT_REV={rev}");
    println!("cargo:rerun-if-changed=build.rs");
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets it"));
    println!(
        "cargo:rustc-env=ENSEMBLE_SOURCE_HASH={}",
        source_hash(&root)
    );
    // A directory is scanned whole: any edit under src/ runs this again.
    for p in ["src", "Cargo.toml", "Cargo.lock"] {
        watch(&root.join(p));
    }
    // Rebuild when HEAD moves: HEAD itself (a checkout), and the branch it
    // points at (a commit), loose or packed; worktrees keep refs in the
    // common git folder.
    if let Some(dir) = git(&["rev-parse", "--git-dir"]).map(PathBuf::from) {
        let common = git(&["rev-parse", "--git-common-dir"])
            .map(PathBuf::from)
            .unwrap_or_else(|| dir.clone());
        watch(&dir.join("HEAD"));
        watch(&common.join("packed-refs"));
        if let Some(r) = git(&["symbolic-ref", "-q", "HEAD"]) {
            watch(&common.join(r));
        }
    }
}
