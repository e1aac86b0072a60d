//! The module rules of ARCHITECTURE.md, checked on the source: motion and
//! kinematics never reach into the simulator or read ground truth.

use std::path::Path;

fn sources(dir: &Path, out: &mut Vec<(String, String)>) {
    for e in std::fs::read_dir(dir).expect("source dir") {
        let p = e.expect("entry").path();
        if p.is_dir() {
            sources(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push((
                p.display().to_string(),
                std::fs::read_to_string(&p).expect("read"),
            ));
        }
    }
}

#[test]
fn perception_and_control_code_do_not_depend_on_the_simulator_or_evaluation() {
    let mut files = Vec::new();
    sources(Path::new("src/robot"), &mut files);
    sources(Path::new("src/eye"), &mut files);
    sources(Path::new("src/grasp"), &mut files);
    sources(Path::new("src/hw"), &mut files);
    files.push((
        "src/session.rs".into(),
        std::fs::read_to_string("src/session.rs").expect("read"),
    ));
    for f in ["src/fusion.rs", "src/pipeline.rs"] {
        files.push((f.into(), std::fs::read_to_string(f).expect("read")));
    }
    assert!(files.len() >= 21);
    for (path, text) in files {
        for (n, line) in text.lines().enumerate() {
            let code = line.split("//").next().unwrap_or("");
            for banned in [
                "crate::sim",
                "crate::eval",
                "rapier3d",
                "truth",
                "crate::scene",
                "crate::render",
                "crate::assets",
            ] {
                assert!(
                    !code.contains(banned),
                    "{path}:{}: uses `{banned}`: {line}",
                    n + 1
                );
            }
        }
    }
}
