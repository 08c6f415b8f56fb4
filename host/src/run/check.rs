//! `faultflow check`: what in a run folder, a sweep folder or a model file is sound.
//!
//! Every file that carries a checksum is verified ([`crate::run::integrity`]), every file is
//! parsed as its reader would; nothing is changed.

use crate::cfn::policy::decode_flow;
use crate::width::with_width;
use faultflow_core::bundle::PolicyBundle;
use faultflow_core::{ACT, OBS};
use std::path::{Path, PathBuf};

/// What one file is.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub enum State {
    /// Read back and (where it has one) its checksum matches.
    Sound,
    /// Sound, but written before checksums existed (cannot show damage).
    Unchecked,
    /// Damaged or unreadable, with why.
    Damaged(String),
}

/// One file's finding.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Finding {
    /// The file.
    pub path: PathBuf,
    /// Its state.
    pub state: State,
}

fn finding(path: PathBuf, r: anyhow::Result<State>) -> Finding {
    let state = r.unwrap_or_else(|e| State::Damaged(format!("{e:#}")));
    Finding { path, state }
}

/// A model file: a CFlowNet blob (`.ffpb`) or an exported actor (`model.json`).
pub fn model(path: &Path) -> Finding {
    let r = (|| -> anyhow::Result<State> {
        let bytes = std::fs::read(path)?;
        if bytes.starts_with(&faultflow_core::bundle::MAGIC) {
            let (h, _) = PolicyBundle::<OBS, ACT, 32, 32>::peek_header(&bytes)?;
            let hidden = h.dims.hidden as usize;
            if h.context.is_some() {
                with_width!(CFN, hidden, conditioned_blob_decodes(&bytes))?;
            } else {
                with_width!(CFN, hidden, blob_decodes(&bytes))?;
            }
            Ok(State::Sound)
        } else {
            let text = String::from_utf8(bytes)?;
            crate::rl::parse_model(&path.display().to_string(), &text)?;
            Ok(sealed_state(&text))
        }
    })();
    finding(path.to_path_buf(), r)
}

/// A JSON file that read back: sound when it carries a checksum (which matched).
fn sealed_state(text: &str) -> State {
    if crate::run::integrity::is_sealed(text) {
        State::Sound
    } else {
        State::Unchecked
    }
}

fn blob_decodes<const H: usize>(bytes: &[u8]) -> anyhow::Result<()> {
    decode_flow::<OBS, H>(bytes)?;
    Ok(())
}

/// A blob conditioned on the fault context (format version 4).
fn conditioned_blob_decodes<const H: usize>(bytes: &[u8]) -> anyhow::Result<()> {
    decode_flow::<{ faultflow_core::context::CONDITIONED_STATE }, H>(bytes)?;
    Ok(())
}

fn checkpoint(path: &Path) -> Finding {
    let r = (|| -> anyhow::Result<State> {
        let bytes = std::fs::read(path)?;
        let what = path.display().to_string();
        match crate::run::integrity::open_bytes(&what, &bytes, crate::run::dir::CHECKPOINT_MAGIC)? {
            Some(_) => Ok(State::Sound),
            None if bytes.starts_with(crate::run::dir::CHECKPOINT_MAGIC_V1) => Ok(State::Unchecked),
            None => anyhow::bail!("not a faultflow checkpoint"),
        }
    })();
    finding(path.to_path_buf(), r)
}

/// Every file of a run folder.
pub fn run_folder(dir: &Path) -> Vec<Finding> {
    let mut out = Vec::new();
    let cfg = dir.join("config.json");
    let r = std::fs::read_to_string(&cfg)
        .map_err(anyhow::Error::from)
        .and_then(|text| {
            crate::run::integrity::open_json(&cfg.display().to_string(), &text)?;
            Ok(sealed_state(&text))
        });
    out.push(finding(cfg.clone(), r));
    for name in ["checkpoint.bin", "checkpoint.prev.bin"] {
        let p = dir.join(name);
        if p.exists() {
            out.push(checkpoint(&p));
        }
    }
    if dir.join("evals.csv").exists() {
        out.push(finding(
            dir.join("evals.csv"),
            crate::run::dir::read_evals(dir).map(|_| State::Unchecked),
        ));
    }
    if dir.join("done.json").exists() {
        out.push(finding(
            dir.join("done.json"),
            crate::run::dir::read_done(dir).map(|_| State::Unchecked),
        ));
    }
    for name in ["model.json", "model.ffpb"] {
        let p = dir.join(name);
        if p.exists() {
            out.push(model(&p));
        }
    }
    out
}

/// A run folder, a sweep folder (every run folder below it) or a model file.
pub fn path(p: &Path) -> anyhow::Result<Vec<Finding>> {
    if p.is_file() {
        return Ok(vec![model(p)]);
    }
    if p.join("config.json").exists() {
        return Ok(run_folder(p));
    }
    if !p.is_dir() {
        anyhow::bail!("{} is neither a folder nor a file", p.display());
    }
    // A sweep: every folder below holding a config.json.
    let mut out = Vec::new();
    let mut stack = vec![p.to_path_buf()];
    while let Some(d) = stack.pop() {
        let mut entries: Vec<PathBuf> = std::fs::read_dir(&d)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|e| e.is_dir())
            .collect();
        entries.sort();
        for e in entries.into_iter().rev() {
            if e.join("config.json").exists() {
                out.extend(run_folder(&e));
            } else {
                stack.push(e);
            }
        }
    }
    if out.is_empty() {
        anyhow::bail!(
            "{} holds no run folder (no config.json below it)",
            p.display()
        );
    }
    Ok(out)
}
