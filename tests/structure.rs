//! The structure of the source (ARCHITECTURE.md, "Layers"): no import loop between the
//! files of src/ and no import up the layers, as scripts/check_imports.py measures them.

use std::path::Path;
use std::process::Command;

#[test]
fn no_import_loops_and_no_imports_up_the_layers() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = Command::new("python3")
        .arg(root.join("scripts/check_imports.py"))
        .arg("--root")
        .arg(root)
        .output()
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "scripts/check_imports.py:\n{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("import loops between files 0, imports up the layers 0"),
        "{stdout}"
    );
}
