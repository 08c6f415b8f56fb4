//! The step's hyperparameters: `K`, the core's [`FlowForm`] (which loss), the linear
//! reward's shift, the optimisers; and their `config.json` layout, which predates the form.

use faultflow_core::FlowForm;
use faultflow_core::form::ExpLn;
use faultflow_core::nn::AdamConfig;
use serde::{Deserialize, Serialize};

/// Hyperparameters of one step.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "StepConfigRepr", into = "StepConfigRepr")]
pub struct StepConfig {
    /// `K`, uniform actions per state (λ = K + 1).
    pub flow_actions: usize,
    /// How the flow network is read and which loss trains it.
    pub form: FlowForm,
    /// `shift` of the linear terminal reward `R = max(0, shift + r)` (the reference: 1).
    pub reward_shift: f32,
    /// Adam of the flow network.
    pub flow_adam: AdamConfig,
    /// Adam of the retrieval network.
    pub retrieval_adam: AdamConfig,
    /// Update the flow network.
    pub train_flow: bool,
    /// Update the retrieval network.
    pub train_retrieval: bool,
}

impl StepConfig {
    /// The reference's loss with `K` actions and the given learning rates.
    pub fn reference(k: usize, flow_lr: f32, retrieval_lr: f32) -> Self {
        Self {
            flow_actions: k,
            form: FlowForm::REFERENCE,
            reward_shift: 1.0,
            flow_adam: AdamConfig {
                lr: flow_lr,
                ..AdamConfig::DEFAULT
            },
            retrieval_adam: AdamConfig {
                lr: retrieval_lr,
                ..AdamConfig::DEFAULT
            },
            train_flow: true,
            train_retrieval: true,
        }
    }

    /// The flow-matching target of a terminal state whose last reward is `r_last`.
    pub(super) fn terminal_target(&self, r_last: f32) -> f32 {
        let lambda = (self.flow_actions + 1) as f32;
        self.form
            .terminal_target_in::<f32, StdMath>(lambda, self.reward_shift, r_last)
    }
}

/// std's exponential and logarithms: the host trainer's arithmetic since its first runs
/// (libm's, the core's, round differently).
struct StdMath;

impl ExpLn<f32> for StdMath {
    fn exp(x: f32) -> f32 {
        f32::exp(x)
    }
    fn ln(x: f32) -> f32 {
        f32::ln(x)
    }
    fn ln_1p(x: f32) -> f32 {
        f32::ln_1p(x)
    }
}

/// How `config.json` lays a [`StepConfig`] out (from before it held a [`FlowForm`]): the
/// form's fields flat, its terminal β as [`TerminalReward`]. Old runs resume unchanged.
#[derive(Serialize, Deserialize)]
struct StepConfigRepr {
    flow_actions: usize,
    reward_shift: f32,
    terminal: TerminalReward,
    step_beta: f32,
    flow_scale: f32,
    #[serde(default)]
    log_flow: bool,
    #[serde(default)]
    residual: bool,
    #[serde(default)]
    observed_parent: bool,
    #[serde(default)]
    time_feature: bool,
    flow_adam: AdamConfig,
    retrieval_adam: AdamConfig,
    train_flow: bool,
    train_retrieval: bool,
}

/// The terminal reward as `config.json` names it.
#[derive(Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
enum TerminalReward {
    /// `R = max(0, shift + r)` (the form's `terminal_beta = 0`).
    Linear,
    /// `R = exp(β·r)`.
    Exp { beta: f32 },
}

impl TryFrom<StepConfigRepr> for StepConfig {
    type Error = &'static str;

    fn try_from(r: StepConfigRepr) -> Result<Self, Self::Error> {
        let terminal_beta = match r.terminal {
            TerminalReward::Linear => 0.0,
            // The form reads β ≤ 0 as the linear reward.
            TerminalReward::Exp { beta } if beta > 0.0 && beta.is_finite() => beta,
            TerminalReward::Exp { .. } => return Err("the exp terminal reward needs β > 0"),
        };
        Ok(Self {
            flow_actions: r.flow_actions,
            form: FlowForm {
                log_flow: r.log_flow,
                residual: r.residual,
                observed_parent: r.observed_parent,
                time_feature: r.time_feature,
                step_beta: r.step_beta,
                terminal_beta,
                flow_scale: r.flow_scale,
            },
            reward_shift: r.reward_shift,
            flow_adam: r.flow_adam,
            retrieval_adam: r.retrieval_adam,
            train_flow: r.train_flow,
            train_retrieval: r.train_retrieval,
        })
    }
}

impl From<StepConfig> for StepConfigRepr {
    fn from(c: StepConfig) -> Self {
        let f = c.form;
        Self {
            flow_actions: c.flow_actions,
            reward_shift: c.reward_shift,
            terminal: if f.terminal_beta > 0.0 {
                TerminalReward::Exp {
                    beta: f.terminal_beta,
                }
            } else {
                TerminalReward::Linear
            },
            step_beta: f.step_beta,
            flow_scale: f.flow_scale,
            log_flow: f.log_flow,
            residual: f.residual,
            observed_parent: f.observed_parent,
            time_feature: f.time_feature,
            flow_adam: c.flow_adam,
            retrieval_adam: c.retrieval_adam,
            train_flow: c.train_flow,
            train_retrieval: c.train_retrieval,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The `step` object of a `device-log` run's `config.json`, as written before the config
    /// held a `FlowForm`.
    const DEVICE_LOG: &str = r#"{
        "flow_actions": 15,
        "flow_adam": {"beta1": 0.8999999761581421, "beta2": 0.9990000128746033,
            "clip_norm": null, "eps": 9.99999993922529e-9, "lr": 0.0010000000474974513},
        "flow_scale": 1.0, "log_flow": true, "observed_parent": true, "residual": true,
        "retrieval_adam": {"beta1": 0.8999999761581421, "beta2": 0.9990000128746033,
            "clip_norm": null, "eps": 9.99999993922529e-9, "lr": 0.0003000000142492354},
        "reward_shift": 0.0, "step_beta": 30.0, "terminal": {"exp": {"beta": 30.0}},
        "time_feature": true, "train_flow": true, "train_retrieval": true
    }"#;

    #[test]
    fn config_json_keeps_its_layout() {
        let old: serde_json::Value = serde_json::from_str(DEVICE_LOG).unwrap();
        let c: StepConfig = serde_json::from_value(old.clone()).unwrap();
        let mut want = StepConfig::reference(15, 1e-3, 3e-4);
        want.form = FlowForm {
            step_beta: 30.0,
            terminal_beta: 30.0,
            ..FlowForm::LOG_RESIDUAL
        };
        want.reward_shift = 0.0;
        assert_eq!(c, want);
        assert_eq!(serde_json::to_value(c).unwrap(), old);
        // The reference form, from a run made before the log-flow flags existed.
        let mut v = serde_json::to_value(StepConfig::reference(99, 3e-4, 3e-5)).unwrap();
        assert_eq!(v["terminal"], "linear");
        for k in ["log_flow", "residual", "observed_parent", "time_feature"] {
            v.as_object_mut().unwrap().remove(k);
        }
        let c: StepConfig = serde_json::from_value(v).unwrap();
        assert_eq!(c, StepConfig::reference(99, 3e-4, 3e-5));
        // R = exp(β·r) with β ≤ 0 has no form (the form reads it as the linear reward).
        let bad = DEVICE_LOG.replace(r#""beta": 30.0"#, r#""beta": 0.0"#);
        assert!(serde_json::from_str::<StepConfig>(&bad).is_err());
    }
}
