//! The update step against values known by hand.

use ddpg::burn::module::{Module, Param};
use ddpg::burn::nn::Linear;
use ddpg::burn::tensor::{Device, Tensor, TensorData};
use ddpg::{soft_update, Agent, AgentConfig, Minibatch, NoiseConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::common::{parameters, random_minibatch, small_config};

/// A 3-state chain s0 -> s1 -> s2 -> end, reward 1 per step whatever the action, so
/// Q(s2) = 1, Q(s1) = 1 + gamma, Q(s0) = 1 + gamma + gamma^2 for every action.
#[test]
fn critic_learns_the_known_q_of_a_deterministic_chain() {
    let gamma = 0.9f32;
    let config = AgentConfig {
        obs_dim: 3,
        actor_hidden_sizes: [16, 16],
        critic_hidden_sizes: [32, 16],
        critic_learning_rate: 3e-3,
        gamma,
        tau: 0.05,
        seed: 5,
        ..AgentConfig::default()
    };
    let mut agent = Agent::new(&config, &NoiseConfig::default()).unwrap();
    let one_hot = |state: usize| {
        let mut obs = [0.0f32; 3];
        obs[state] = 1.0;
        obs
    };
    let bounds = config.action_bounds();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut random_action = move || -> [f32; 2] {
        [rng.random_range(bounds[0].0..bounds[0].1), rng.random_range(bounds[1].0..bounds[1].1)]
    };
    let mut batch = Minibatch::with_capacity(96, 3, 2);
    for _ in 0..32 {
        batch.push(&one_hot(0), &random_action(), 1.0, &one_hot(1), false);
        batch.push(&one_hot(1), &random_action(), 1.0, &one_hot(2), false);
        batch.push(&one_hot(2), &random_action(), 1.0, &[0.0; 3], true);
    }
    for _ in 0..1500 {
        agent.update(&batch);
    }
    let known_q = [1.0 + gamma + gamma * gamma, 1.0 + gamma, 1.0];
    for (state, known) in known_q.iter().enumerate() {
        for _ in 0..5 {
            let q = agent.q_values(&one_hot(state), &random_action(), 1)[0];
            assert!((q - known).abs() < 0.05, "Q(s{state}) = {q}, known {known}");
        }
    }
}

#[test]
fn the_actor_step_raises_q_and_leaves_the_critic() {
    let config = small_config(4);
    let mut agent = Agent::new(&config, &NoiseConfig::default()).unwrap();
    let batch = random_minibatch(&config, 64, 3);
    for _ in 0..20 {
        agent.critic_step(&batch);
    }
    let mean = |values: Vec<f32>| values.iter().sum::<f32>() / values.len() as f32;
    let critic_before = parameters(agent.critic());
    let q_before = mean(agent.q_values_of_policy(&batch.obs, batch.len()));
    let mut losses = Vec::new();
    for _ in 0..30 {
        losses.push(agent.actor_step(&batch).loss);
    }
    let q_after = mean(agent.q_values_of_policy(&batch.obs, batch.len()));
    assert!(q_after > q_before + 1e-3, "Q(s, mu(s)) went from {q_before} to {q_after}");
    assert!(losses.last().unwrap() < losses.first().unwrap(), "actor loss {losses:?}");
    assert_eq!(parameters(agent.critic()), critic_before, "the actor step must not move the critic");
}

fn linear(weights: [f32; 4], biases: [f32; 2], device: &Device) -> Linear {
    ddpg::networks::linear_from_values(2, 2, weights.to_vec(), biases.to_vec(), device)
}

#[test]
fn soft_update_equals_the_formula_on_hand_values() {
    let device = Device::flex();
    let online = linear([1.0, 2.0, 3.0, 4.0], [0.5, -0.5], &device.clone().autodiff());
    // The target shares the online parameter ids, as one made by `valid()` does.
    let values = linear([-1.0, 0.0, 10.0, 0.25], [2.0, 8.0], &device);
    let target = Linear {
        weight: Param::initialized(online.weight.id, values.weight.val()),
        bias: Some(Param::initialized(online.bias.as_ref().unwrap().id, values.bias.as_ref().unwrap().val())),
    };
    let tau = 0.25f32;
    let updated = soft_update(target, &online, tau);
    // theta' <- tau theta + (1 - tau) theta', by hand:
    assert_eq!(
        parameters(&updated),
        vec![
            vec![0.25 * 1.0 - 0.75 * 1.0, 0.25 * 2.0 + 0.75 * 0.0, 0.25 * 3.0 + 0.75 * 10.0, 0.25 * 4.0 + 0.75 * 0.25],
            vec![0.25 * 0.5 + 0.75 * 2.0, 0.25 * -0.5 + 0.75 * 8.0],
        ]
    );
    assert_eq!(parameters(&updated), vec![vec![-0.5, 0.5, 8.25, 1.1875], vec![1.625, 5.875]]);
    // Twice: the formula applied to its own result.
    let twice = soft_update(updated, &online, tau);
    let expected: Vec<f32> = [-0.5f32, 0.5, 8.25, 1.1875]
        .iter()
        .zip([1.0f32, 2.0, 3.0, 4.0])
        .map(|(target, online)| tau * online + (1.0 - tau) * target)
        .collect();
    assert_eq!(parameters(&twice)[0], expected);
}

#[test]
fn agent_targets_follow_tau_after_each_update() {
    let config = AgentConfig { tau: 1.0, ..small_config(4) };
    let mut agent = Agent::new(&config, &NoiseConfig::default()).unwrap();
    let batch = random_minibatch(&config, 32, 4);
    agent.update(&batch);
    // tau = 1: the targets are copies of the updated online networks.
    assert_eq!(parameters(agent.target_actor()), parameters(agent.actor()));
    assert_eq!(parameters(agent.target_critic()), parameters(agent.critic()));

    let config = small_config(4);
    let mut agent = Agent::new(&config, &NoiseConfig::default()).unwrap();
    let target_before = parameters(agent.target_critic());
    agent.update(&batch);
    let online_after = parameters(agent.critic());
    let tau = config.tau;
    for ((target, before), online) in parameters(agent.target_critic()).iter().zip(&target_before).zip(&online_after) {
        for ((target, before), online) in target.iter().zip(before).zip(online) {
            assert!((target - (tau * online + (1.0 - tau) * before)).abs() < 1e-7);
        }
    }
}

#[test]
fn terminal_targets_are_not_bootstrapped_and_truncated_ones_are() {
    let config = small_config(4);
    let agent = Agent::new(&config, &NoiseConfig::default()).unwrap();
    let obs = [0.1, 0.2, 0.3, 0.4];
    let next_obs = [0.9, 0.8, 0.7, 0.6];
    let action = [0.2, -0.1];
    let reward = 0.75;
    let mut batch = Minibatch::default();
    batch.push(&obs, &action, reward, &next_obs, true); // terminal: collision, map explored
    batch.push(&obs, &action, reward, &next_obs, false); // truncated: step limit
    let targets = agent.bellman_targets(&batch);
    // Fresh agent: the targets equal the online networks, so Q'(s', mu'(s')) is the online value.
    let next_q = agent.q_values_of_policy(&next_obs, 1)[0];
    assert!(next_q.abs() > 1e-3, "the check needs a non-zero bootstrap, got {next_q}");
    assert_eq!(targets[0], reward, "a terminal transition is not bootstrapped");
    let bootstrapped = reward + config.gamma * next_q;
    assert!((targets[1] - bootstrapped).abs() < 1e-6, "{} vs {bootstrapped}", targets[1]);
    assert_ne!(targets[0], targets[1]);
}

#[test]
fn update_reports_its_losses_mean_q_and_gradient_norms() {
    let config = small_config(4);
    let mut agent = Agent::new(&config, &NoiseConfig::default()).unwrap();
    let batch = random_minibatch(&config, 32, 6);
    let expected_mean_q = agent.q_values(&batch.obs, &batch.action, batch.len()).iter().sum::<f32>() / 32.0;
    let targets = agent.bellman_targets(&batch);
    let q = agent.q_values(&batch.obs, &batch.action, batch.len());
    let expected_loss = q.iter().zip(&targets).map(|(q, y)| (y - q).powi(2)).sum::<f32>() / 32.0;
    let report = agent.update(&batch);
    assert!((report.mean_q - expected_mean_q).abs() < 1e-5);
    assert!((report.critic_loss - expected_loss).abs() < 1e-5 * expected_loss.max(1.0));
    assert!(report.critic_gradient_norm > 0.0 && report.critic_gradient_norm.is_finite());
    assert!(report.actor_gradient_norm > 0.0 && report.actor_gradient_norm.is_finite());
    assert_eq!(report.update_count, 1);
    assert_eq!(agent.update_count(), 1);
}

/// The plain tensors the update feeds to the autodiff networks must act as constants that give
/// the same gradients as autodiff inputs.
#[test]
fn plain_inputs_give_the_same_gradients_as_autodiff_inputs() {
    use ddpg::burn::optim::GradientsParams;
    let config = small_config(4);
    let device = Device::flex();
    let train = device.clone().autodiff();
    let critic = ddpg::Critic::new(&config, &train);
    let batch = random_minibatch(&config, 8, 2);
    let gradients_with = |input_device: &Device| {
        let obs = Tensor::<2>::from_data(TensorData::new(batch.obs.clone(), [8, 4]), input_device);
        let action = Tensor::<2>::from_data(TensorData::new(batch.action.clone(), [8, 2]), input_device);
        let loss = critic.forward(obs, action).square().mean();
        let gradients = GradientsParams::from_grads(loss.backward(), &critic);
        let weight: Tensor<2> = gradients.get(critic.obs_hidden_1.weight.id).unwrap();
        weight.into_data().try_into_vec::<f32>().unwrap()
    };
    assert_eq!(gradients_with(&device), gradients_with(&train));
    let _ = critic.valid();
}

/// The gradient threshold equals burn's per-parameter `GradientClipping::Norm` on every
/// parameter, clipped or not, and reports the global norm before clipping.
#[test]
fn the_gradient_threshold_matches_burns_per_parameter_norm_clipping() {
    use ddpg::burn::grad_clipping::GradientClipping;
    use ddpg::burn::module::ModuleVisitor;
    use ddpg::burn::optim::GradientsParams;
    let config = small_config(4);
    let train = Device::flex().autodiff();
    let critic = ddpg::Critic::new(&config, &train);
    let batch = random_minibatch(&config, 16, 12);
    let compute_gradients = || {
        let obs = Tensor::<2>::from_data(TensorData::new(batch.obs.clone(), [16, 4]), &train);
        let action = Tensor::<2>::from_data(TensorData::new(batch.action.clone(), [16, 2]), &train);
        // A large loss, so that some parameters exceed the threshold and some do not.
        let loss = critic.forward(obs, action).sub_scalar(3.0).square().mean();
        GradientsParams::from_grads(loss.backward(), &critic)
    };
    let gradients = compute_gradients();
    // The threshold between the 4th and 5th largest parameter norms: half are clipped.
    struct Norms<'a>(&'a GradientsParams, Vec<f32>);
    impl ModuleVisitor for Norms<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let gradient: Tensor<D> = self.0.get(param.id).unwrap();
            self.1.push(gradient.square().sum().sqrt().into_scalar::<f32>());
        }
    }
    let mut norms = Norms(&gradients, Vec::new());
    critic.visit(&mut norms);
    let mut norms = norms.1;
    norms.sort_by(f32::total_cmp);
    let threshold = 0.5 * (norms[3] + norms[4]);

    struct Compare<'a> {
        ours: &'a GradientsParams,
        original: &'a GradientsParams,
        threshold: f32,
        clipped_count: usize,
        sum_squares: f32,
    }
    impl ModuleVisitor for Compare<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let original: Tensor<D> = self.original.get(param.id).unwrap();
            let values = original.clone().into_data().try_into_vec::<f32>().unwrap();
            let norm = values.iter().map(|v| v * v).sum::<f32>().sqrt();
            self.sum_squares += norm * norm;
            self.clipped_count += usize::from(norm > self.threshold);
            let burn = GradientClipping::Norm(self.threshold).clip_gradient(original);
            let ours: Tensor<D> = self.ours.get(param.id).unwrap();
            let burn = burn.into_data().try_into_vec::<f32>().unwrap();
            let ours = ours.into_data().try_into_vec::<f32>().unwrap();
            for (a, b) in ours.iter().zip(&burn) {
                assert!((a - b).abs() <= 1e-6 * b.abs().max(1e-3), "{a} vs {b}");
            }
        }
    }
    let mut ours = compute_gradients();
    let ([], global_norm) = ddpg::clip_gradients_per_parameter(&critic, &mut ours, threshold, []);
    let mut compare = Compare { ours: &ours, original: &gradients, threshold, clipped_count: 0, sum_squares: 0.0 };
    critic.visit(&mut compare);
    assert_eq!(compare.clipped_count, 4);
    assert!((global_norm - compare.sum_squares.sqrt()).abs() < 1e-4 * global_norm);
}

/// The fused Adam gives burn's `Adam` + `WeightDecayConfig` parameters, step after step.
#[test]
fn fused_adam_equals_burns_adam() {
    use ddpg::burn::optim::decay::WeightDecayConfig;
    use ddpg::burn::optim::{AdamConfig, GradientsParams};
    let config = small_config(4);
    let train = Device::flex().autodiff();
    let start = ddpg::Critic::new(&config, &train);
    let batch = random_minibatch(&config, 16, 13);
    let step_all = |mut optimizer: ddpg::burn::optim::ModuleOptimizer| {
        let mut critic = start.clone();
        for step in 0..6 {
            let obs = Tensor::<2>::from_data(TensorData::new(batch.obs.clone(), [16, 4]), &train);
            let action = Tensor::<2>::from_data(TensorData::new(batch.action.clone(), [16, 2]), &train);
            let loss = critic.forward(obs, action).sub_scalar(step as f32).square().mean();
            let gradients = GradientsParams::from_grads(loss.backward(), &critic);
            critic = optimizer.step(1e-2, critic.clone(), gradients);
        }
        parameters(&critic)
    };
    let burn =
        step_all(AdamConfig::new().with_epsilon(1e-8).with_weight_decay(Some(WeightDecayConfig::new(1e-2))).init());
    let fused = step_all(ddpg::adam::FusedAdam::new(1e-8, 1e-2).into_module_optimizer());
    let start = parameters(&start);
    let (mut moved, mut total) = (0, 0);
    for ((burn, fused), start) in burn.iter().zip(&fused).zip(&start) {
        for ((b, f), s) in burn.iter().zip(fused).zip(start) {
            assert!((b - f).abs() <= 1e-6 * b.abs().max(1.0), "burn {b}, fused {f}");
            moved += usize::from((b - s).abs() > 1e-3);
            total += 1;
        }
    }
    assert!(moved * 2 > total, "only {moved} of {total} parameters moved");
}

#[test]
fn a_learning_rate_scale_scales_the_first_adam_step() {
    // Adam's first step is lr x g / (|g| + eps): proportional to the learning rate. The critic
    // step comes first, so the two agents' critics see the same gradient.
    let config = small_config(4);
    let batch = random_minibatch(&config, 64, 5);
    let step = |scale: Option<f64>| {
        let mut agent = Agent::new(&config, &NoiseConfig::default()).unwrap();
        if let Some(scale) = scale {
            agent.set_learning_rate_scale(scale);
        }
        let before = parameters(agent.critic());
        agent.critic_step(&batch);
        let after = parameters(agent.critic());
        before.iter().flatten().zip(after.iter().flatten()).map(|(b, a)| a - b).collect::<Vec<f32>>()
    };
    let (full, half, unset) = (step(Some(1.0)), step(Some(0.5)), step(None));
    assert_eq!(full, unset, "scale 1 is the config's learning rate");
    assert!(full.iter().any(|d| d.abs() > 1e-4), "the step moved the critic");
    for (f, h) in full.iter().zip(&half) {
        assert!((h - 0.5 * f).abs() <= 2e-3 * f.abs() + 1e-6, "{h} vs half of {f}");
    }
}

/// The behaviour-cloning term: with a large `guide_weight` the actor is pulled to the guide
/// action on the guided rows; with weight 0 the guide is ignored and the update is the paper's.
#[test]
fn a_guide_pulls_the_actor_towards_its_actions_and_weight_zero_ignores_it() {
    let guide_action = [0.3f32, -0.2];
    let guided = |config: &AgentConfig, seed: u64| {
        let mut batch = random_minibatch(config, 64, seed);
        for row in 0..batch.len() {
            batch.guide.extend_from_slice(&guide_action);
            // Every fourth row unguided: its (absurd) guide must not count.
            batch.guide_mask.push(if row % 4 == 3 { 0.0 } else { 1.0 });
            if row % 4 == 3 {
                let at = batch.guide.len() - 2;
                batch.guide[at..].copy_from_slice(&[0.0, 0.4]);
            }
        }
        batch
    };
    let distance = |agent: &Agent, batch: &Minibatch, config: &AgentConfig| {
        let mut actions = vec![0.0; batch.len() * 2];
        agent.act(&batch.obs, batch.len(), &mut actions);
        let bounds = config.action_bounds();
        actions
            .chunks_exact(2)
            .map(|a| {
                (0..2).map(|i| ((a[i] - guide_action[i]) / (0.5 * (bounds[i].1 - bounds[i].0))).powi(2)).sum::<f32>()
            })
            .sum::<f32>()
            / batch.len() as f32
    };

    let config = AgentConfig { guide_weight: 20.0, actor_learning_rate: 3e-3, ..small_config(4) };
    let mut agent = Agent::new(&config, &NoiseConfig::default()).unwrap();
    let batch = guided(&config, 7);
    let before = distance(&agent, &batch, &config);
    let mut first_guide_loss = None;
    for _ in 0..300 {
        let report = agent.update(&batch);
        assert!(report.guide_loss.is_finite() && report.guide_loss >= 0.0, "{report:?}");
        first_guide_loss.get_or_insert(report.guide_loss);
    }
    let after = distance(&agent, &batch, &config);
    assert!(before > 0.05, "the fresh actor is not already at the guide: {before}");
    assert!(after < 0.1 * before, "mean squared distance to the guide {before} -> {after}");
    assert!(first_guide_loss.unwrap() > 0.0);

    // Weight 0: the same updates with and without a guide give the same weights.
    let config = small_config(4);
    let mut with_guide = Agent::new(&config, &NoiseConfig::default()).unwrap();
    let mut without = Agent::new(&config, &NoiseConfig::default()).unwrap();
    let batch = guided(&config, 8);
    let mut plain = batch.clone();
    plain.guide.clear();
    plain.guide_mask.clear();
    for _ in 0..5 {
        assert_eq!(with_guide.update(&batch).guide_loss, 0.0);
        without.update(&plain);
    }
    assert_eq!(parameters(with_guide.actor()), parameters(without.actor()));

    // The guide is part of the training hash (a resume must not change it).
    let guided_config = AgentConfig { guide_weight: 3.0, ..small_config(4) };
    assert_ne!(guided_config.training_config_hash(), small_config(4).training_config_hash());
}

/// With `n_step` n the Bellman target bootstraps with gamma^n (s' is n steps on); terminal rows
/// do not bootstrap at all.
#[test]
fn n_step_targets_bootstrap_with_gamma_to_the_n() {
    let one = small_config(4);
    let three = AgentConfig { n_step: 3, ..one.clone() };
    let batch = random_minibatch(&one, 64, 4);
    let y1 = Agent::new(&one, &NoiseConfig::default()).unwrap().bellman_targets(&batch);
    let y3 = Agent::new(&three, &NoiseConfig::default()).unwrap().bellman_targets(&batch);
    let gamma = one.gamma;
    for row in 0..batch.len() {
        let (r, q1, q3) = (batch.reward[row], y1[row] - batch.reward[row], y3[row] - batch.reward[row]);
        if batch.terminal[row] {
            assert_eq!((q1, q3), (0.0, 0.0), "row {row}");
        } else {
            // Same networks (same seed): gamma Q' against gamma^3 Q'.
            assert!((q3 - q1 * gamma * gamma).abs() < 1e-5 * (1.0 + q1.abs()), "row {row}: r {r}, {q1} {q3}");
        }
    }
    assert!(AgentConfig { n_step: 0, ..one.clone() }.validate().is_err());
    assert!(AgentConfig { n_step: 65, ..one }.validate().is_err());
}

/// Prioritised replay: importance weights scale each row's squared TD error in the critic loss
/// (weight 1 everywhere is the paper's update, bit for bit), and the update keeps each row's
/// |y - Q(s, a)| from before the step.
#[test]
fn importance_weights_scale_the_critic_loss_and_the_update_keeps_td_errors() {
    let config = small_config(4);
    let plain = random_minibatch(&config, 32, 21);
    let mut ones = plain.clone();
    ones.weight = vec![1.0; plain.len()];
    let mut weighted_agent = Agent::new(&config, &NoiseConfig::default()).unwrap();
    let mut plain_agent = Agent::new(&config, &NoiseConfig::default()).unwrap();
    for _ in 0..5 {
        weighted_agent.update(&ones);
        plain_agent.update(&plain);
        assert!(plain_agent.td_abs().is_empty(), "no TD errors kept without weights");
        assert_eq!(weighted_agent.td_abs().len(), plain.len());
    }
    assert_eq!(parameters(weighted_agent.critic()), parameters(plain_agent.critic()));
    assert_eq!(parameters(weighted_agent.actor()), parameters(plain_agent.actor()));

    // Uneven weights: the loss is 1/N sum w_i td_i^2 with td_i = y_i - Q(s_i, a_i) before the step.
    let mut agent = Agent::new(&config, &NoiseConfig::default()).unwrap();
    let mut batch = random_minibatch(&config, 32, 22);
    batch.weight = (0..batch.len()).map(|i| 0.05 + (i % 4) as f32 * 0.3).collect();
    let targets = agent.bellman_targets(&batch);
    let q = agent.q_values(&batch.obs, &batch.action, batch.len());
    let report = agent.update(&batch);
    let td = agent.td_abs();
    let mut expected_loss = 0.0f64;
    for i in 0..batch.len() {
        let expected = (targets[i] - q[i]).abs();
        assert!((td[i] - expected).abs() < 1e-5, "row {i}: |td| {} != {expected}", td[i]);
        expected_loss += (batch.weight[i] * td[i] * td[i]) as f64 / batch.len() as f64;
    }
    assert!(
        (report.critic_loss as f64 - expected_loss).abs() < 1e-5 * expected_loss.max(1.0),
        "{} != {expected_loss}",
        report.critic_loss
    );
    let unweighted: f64 = td.iter().map(|&t| (t * t) as f64).sum::<f64>() / batch.len() as f64;
    assert!((report.critic_loss as f64 - unweighted).abs() > 1e-3 * unweighted, "the weights changed the loss");
}

/// TD3's target (agent.twin_critics, agent.target_noise): r + gamma min(Q1', Q2') at mu'(s'),
/// the noise clipped and the action kept in bounds; the first critic is the single critic's.
#[test]
fn twin_critics_take_the_smaller_target_and_target_noise_moves_the_target_action() {
    let single = small_config(4);
    let twin = AgentConfig { twin_critics: true, ..single.clone() };
    let batch = random_minibatch(&single, 64, 8);
    let one = Agent::new(&single, &NoiseConfig::default()).unwrap();
    let two = Agent::new(&twin, &NoiseConfig::default()).unwrap();
    assert_eq!(parameters(one.actor()), parameters(two.actor()));
    let q1 = one.q_values(&batch.obs, &batch.action, batch.len());
    assert_eq!(q1, two.q_values(&batch.obs, &batch.action, batch.len()), "the first critic is the single one");
    let rows = batch.len();
    let device = Device::flex();
    let tensor = |v: &[f32], c: usize| Tensor::<2>::from_data(TensorData::new(v.to_vec(), [rows, c]), &device);
    let next_obs = tensor(&batch.next_obs, single.obs_dim);
    let next_action = two.target_actor().forward(next_obs.clone());
    let read = |t: Tensor<2>| t.into_data().try_to_vec::<f32>().unwrap();
    let target_q1 = read(two.target_critic().forward(next_obs.clone(), next_action.clone()));
    let target_q2 = read(two.target_critic().twin_forward(next_obs.clone(), next_action.clone()).expect("a twin"));
    assert!(target_q1.iter().zip(&target_q2).any(|(a, b)| (a - b).abs() > 1e-3), "the twin has its own weights");
    let y = two.bellman_targets(&batch);
    for row in 0..rows {
        let discount = if batch.terminal[row] { 0.0 } else { twin.gamma };
        let expected = batch.reward[row] + discount * target_q1[row].min(target_q2[row]);
        assert!((y[row] - expected).abs() < 1e-5, "row {row}: {} vs {expected}", y[row]);
    }
    // Target noise: other targets, the same for the same seed and update count.
    let noisy = AgentConfig { target_noise: 0.2, target_noise_clip: 0.1, ..single.clone() };
    let a = Agent::new(&noisy, &NoiseConfig::default()).unwrap();
    let (ya, y1) = (a.bellman_targets(&batch), one.bellman_targets(&batch));
    assert_eq!(ya, Agent::new(&noisy, &NoiseConfig::default()).unwrap().bellman_targets(&batch));
    assert!(ya.iter().zip(&y1).filter(|(a, b)| a != b).count() > rows / 2, "the noise moved few targets");
    assert!(AgentConfig { target_noise: -0.1, ..single.clone() }.validate().is_err());
    assert!(AgentConfig { target_noise_clip: 0.0, ..single }.validate().is_err());
}

/// The Q-filter (agent.guide_q_filter): the guide is cloned only on the guided rows where the
/// critic rates its action above mu(s); without the filter on every guided row.
#[test]
fn the_q_filter_clones_the_guide_only_where_the_critic_rates_it_higher() {
    let config = AgentConfig { guide_weight: 5.0, guide_q_filter: true, ..small_config(4) };
    let mut batch = random_minibatch(&config, 64, 11);
    let rows = batch.len();
    // The guide: each row's own (random) action; every fourth row unguided.
    batch.guide = batch.action.clone();
    batch.guide_mask = (0..rows).map(|row| if row % 4 == 3 { 0.0 } else { 1.0 }).collect();
    let trained = |config: &AgentConfig| {
        let mut agent = Agent::new(config, &NoiseConfig::default()).unwrap();
        for _ in 0..20 {
            agent.critic_step(&batch);
        }
        agent
    };
    let mut agent = trained(&config);
    let q_guide = agent.q_values(&batch.obs, &batch.guide, rows);
    let q_policy = agent.q_values_of_policy(&batch.obs, rows);
    let better = (0..rows).filter(|&row| batch.guide_mask[row] > 0.0 && q_guide[row] > q_policy[row]).count();
    assert!(better > 0 && better < 48, "want rows both ways, {better} of 48 guided rows rate the guide higher");
    let report = agent.actor_step(&batch);
    assert!((report.guide_share - better as f32 / rows as f32).abs() < 1e-6, "{report:?}, {better} rows");
    assert!(report.guide_loss > 0.0, "{report:?}");

    let unfiltered = AgentConfig { guide_q_filter: false, ..config.clone() };
    assert_eq!(trained(&unfiltered).actor_step(&batch).guide_share, 0.75);
    // Part of the training hash; refused without a guide weight, naming the field.
    assert_ne!(config.training_config_hash(), unfiltered.training_config_hash());
    let error = AgentConfig { guide_weight: 0.0, ..config }.validate().unwrap_err();
    assert_eq!(error.field, "agent.guide_q_filter");
}
