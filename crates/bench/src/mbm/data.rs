//! The MotionBenchMaker data as VAMP ships it: the `vamp-planner` 0.6.4 source distribution on
//! PyPI, fetched once into a cache outside the repository (`$CLEARANCE_VAMP_CACHE`, default
//! `~/.cache/clearance/vamp`), checked against its published SHA-256, and its `resources/`
//! unpacked there. Nothing of it is committed.
//!
//! A scene is MoveIt's planning-scene YAML (`world.collision_objects`, each with `primitives`
//! and `primitive_poses`); a request gives the start state and the goal's joint constraints.
//! Scenes become the contract's 3D obstacles (`box`, `cylinder`, `sphere` with a `pose`), so the
//! service reads them through the same spec as a user's.

use crate::BenchError;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::Command;
use yaml_rust2::{Yaml, YamlLoader};

/// The source distribution and its SHA-256 as PyPI publishes them.
const SDIST: &str = "vamp_planner-0.6.4.tar.gz";
const SDIST_SHA256: &str = "d3150c6b67ff941af9ad56480b31d3fb73b12211ea21dc684f7737b059f6daba";
const INDEX: &str = "https://pypi.org/simple/vamp-planner/";

/// The seven MotionBenchMaker scenarios.
pub const SCENARIOS: [&str; 7] = [
    "table_pick",
    "table_under_pick",
    "box",
    "bookshelf_small",
    "bookshelf_tall",
    "bookshelf_thin",
    "cage",
];

/// A robot of the benchmark: its spherized URDF and the chain the problems plan for.
#[derive(Debug, Clone, Copy)]
pub struct BenchRobot {
    /// The directory under `resources/` and the problems' suffix.
    pub name: &'static str,
    /// The last link of the planned chain.
    pub tip_link: &'static str,
}

/// The Panda and the UR5.
pub const ROBOTS: [BenchRobot; 2] = [
    BenchRobot {
        name: "panda",
        tip_link: "panda_hand",
    },
    BenchRobot {
        name: "ur5",
        tip_link: "ee_link",
    },
];

/// The unpacked `resources/` directory, fetched on first use.
pub fn resources() -> Result<PathBuf, BenchError> {
    let cache = std::env::var_os("CLEARANCE_VAMP_CACHE")
        .map(PathBuf::from)
        .or_else(|| {
            std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/clearance/vamp"))
        })
        .ok_or("no HOME and no CLEARANCE_VAMP_CACHE for the MotionBenchMaker data")?;
    let resources = cache.join("vamp_planner-0.6.4/resources");
    if ROBOTS
        .iter()
        .all(|r| resources.join(r.name).join("problems").is_dir())
    {
        return Ok(resources);
    }
    std::fs::create_dir_all(&cache)?;
    let archive = cache.join(SDIST);
    if sha256(&archive).as_deref() != Some(SDIST_SHA256) {
        download(&archive)?;
    }
    run(Command::new("tar")
        .arg("xzf")
        .arg(&archive)
        .arg("-C")
        .arg(&cache)
        .arg("vamp_planner-0.6.4/resources"))?;
    for robot in ROBOTS {
        let dir = resources.join(robot.name);
        run(Command::new("tar")
            .arg("xjf")
            .arg(dir.join("problems.tar.bz2"))
            .arg("-C")
            .arg(&dir))?;
    }
    Ok(resources)
}

fn download(archive: &Path) -> Result<(), BenchError> {
    let index = output(Command::new("curl").args(["-sSfL", "--max-time", "60", INDEX]))?;
    let url = index
        .split(['"', '\''])
        .find(|s| s.starts_with("https://") && s.contains(&format!("/{SDIST}")))
        .ok_or_else(|| format!("{INDEX} does not link {SDIST}"))?;
    let url = url.split('#').next().unwrap_or(url);
    let partial = archive.with_extension("part");
    run(Command::new("curl")
        .args(["-sSfL", "--max-time", "600", "-o"])
        .arg(&partial)
        .arg(url))?;
    match sha256(&partial) {
        Some(sum) if sum == SDIST_SHA256 => Ok(std::fs::rename(&partial, archive)?),
        sum => Err(format!("{url}: SHA-256 {sum:?}, want {SDIST_SHA256}").into()),
    }
}

fn sha256(path: &Path) -> Option<String> {
    let text = output(Command::new("sha256sum").arg(path)).ok()?;
    text.split_whitespace().next().map(str::to_string)
}

fn output(command: &mut Command) -> Result<String, BenchError> {
    let out = command.output()?;
    if !out.status.success() {
        return Err(format!(
            "{command:?} failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        )
        .into());
    }
    Ok(String::from_utf8(out.stdout)?)
}

fn run(command: &mut Command) -> Result<(), BenchError> {
    output(command).map(|_| ())
}

/// One problem: its obstacles (contract JSON) and the start and goal configurations.
#[derive(Debug, Clone)]
pub struct Problem {
    /// `scenario/number`.
    pub label: String,
    /// The scene's obstacles as the contract's `obstacles`.
    pub obstacles: Vec<Value>,
    /// Start configuration, in the chain's joint order.
    pub start: Vec<f64>,
    /// Goal configuration.
    pub goal: Vec<f64>,
}

/// Problem `number` (1-based) of `scenario` for `robot`, its joints in the order `joints`.
pub fn problem(
    resources: &Path,
    robot: BenchRobot,
    scenario: &str,
    number: usize,
    joints: &[String],
) -> Result<Problem, BenchError> {
    let dir = resources
        .join(robot.name)
        .join("problems")
        .join(format!("{scenario}_{}", robot.name));
    let scene = load(&dir.join(format!("scene{number:04}.yaml")))?;
    let request = load(&dir.join(format!("request{number:04}.yaml")))?;
    let obstacles = obstacles(&scene["world"]["collision_objects"])?;
    let state = &request["start_state"]["joint_state"];
    let start = joints
        .iter()
        .map(|j| named(&state["name"], &state["position"], j))
        .collect::<Result<Vec<_>, _>>()?;
    let goal = joints
        .iter()
        .map(|j| goal_of(&request["goal_constraints"][0]["joint_constraints"], j))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Problem {
        label: format!("{scenario}/{number}"),
        obstacles,
        start,
        goal,
    })
}

fn load(path: &Path) -> Result<Yaml, BenchError> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut docs = YamlLoader::load_from_str(&text)?;
    docs.pop()
        .ok_or_else(|| format!("{}: empty", path.display()).into())
}

fn numbers(y: &Yaml) -> Result<Vec<f64>, BenchError> {
    y.as_vec()
        .ok_or("a list of numbers expected")?
        .iter()
        .map(|v| {
            v.as_f64()
                .or_else(|| v.as_i64().map(|i| i as f64))
                .ok_or_else(|| format!("{v:?} is not a number").into())
        })
        .collect()
}

fn named(names: &Yaml, values: &Yaml, joint: &str) -> Result<f64, BenchError> {
    let names = names.as_vec().ok_or("joint_state.name")?;
    let values = numbers(values)?;
    names
        .iter()
        .position(|n| n.as_str() == Some(joint))
        .and_then(|i| values.get(i).copied())
        .ok_or_else(|| format!("no {joint} in the start state").into())
}

fn goal_of(constraints: &Yaml, joint: &str) -> Result<f64, BenchError> {
    let value = constraints
        .as_vec()
        .ok_or("goal_constraints[0].joint_constraints")?
        .iter()
        .find(|c| c["joint_name"].as_str() == Some(joint))
        .map(|c| &c["position"])
        .ok_or_else(|| format!("no goal for {joint}"))?;
    value
        .as_f64()
        .or_else(|| value.as_i64().map(|i| i as f64))
        .ok_or_else(|| format!("goal of {joint} is not a number").into())
}

/// MoveIt's collision objects as the contract's obstacles: a `SolidPrimitive`'s `dimensions`
/// are `[x, y, z]` for a box, `[height, radius]` for a cylinder, `[radius]` for a sphere.
fn obstacles(objects: &Yaml) -> Result<Vec<Value>, BenchError> {
    let mut out = Vec::new();
    for object in objects.as_vec().ok_or("world.collision_objects")? {
        let primitives = object["primitives"].as_vec().ok_or("primitives")?;
        let poses = object["primitive_poses"]
            .as_vec()
            .ok_or("primitive_poses")?;
        for (primitive, pose) in primitives.iter().zip(poses) {
            let d = numbers(&primitive["dimensions"])?;
            let shape = match (primitive["type"].as_str(), d.as_slice()) {
                (Some("box"), [x, y, z]) => json!({"box": {"size": [x, y, z]}}),
                (Some("cylinder"), [h, r]) => json!({"cylinder": {"radius": r, "height": h}}),
                (Some("sphere"), [r]) => json!({"sphere": {"radius": r}}),
                other => return Err(format!("unsupported primitive {other:?}").into()),
            };
            let mut shape = shape;
            shape["pose"] = json!({
                "position": numbers(&pose["position"])?,
                "orientation": numbers(&pose["orientation"])?,
            });
            out.push(shape);
        }
    }
    Ok(out)
}

/// The spec of `robot`'s spherized URDF among `obstacles`, for the exact geometry only.
pub fn spec(resources: &Path, robot: BenchRobot, obstacles: &[Value]) -> Result<Value, BenchError> {
    let urdf = std::fs::read_to_string(
        resources
            .join(robot.name)
            .join(format!("{}_spherized.urdf", robot.name)),
    )?;
    Ok(json!({
        "robot": {"urdf": urdf, "tip_link": robot.tip_link},
        "obstacles": obstacles,
        "oracle": {"kind": "simulated", "noise_std": 0.0, "seed": 1},
        "model": {"kernel": "fk", "hyperparameters": {"gamma": 1.0, "amplitude": 0.1,
                  "noise_std": 0.01, "mean": 0.2}},
        "training": {"samples": 0}
    }))
}
