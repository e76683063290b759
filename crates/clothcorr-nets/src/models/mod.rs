//! Models assembled from the layers, with serde configs and safetensors weights.
//!
//! Every model takes batches as `[B, N, C]` tensors plus the index structures it needs (a
//! batched [`GraphEdges`](crate::layers::GraphEdges) over the `B·N` rows for the graph models),
//! checks them (shape, emptiness, NaN) and returns a [`NetsError`](crate::NetsError) on bad
//! input.

mod common;
mod corrnet;
mod flownet;
mod hac;
mod picknet;

pub use common::{clouds_tensor, init_seeded, knn_graph, knn_index, mesh_graph};
pub use corrnet::{CorrNet, CorrNetConfig, CorrNetOutput};
pub use flownet::{FlowHead, FlowNet3d, FlowNet3dConfig, NodeDegree, Octaves, weighted_flow_loss};
pub use hac::{
    ActorMap, CriticMap, HacMapConfig, PointNet2Config, PointNet2Index, PointNet2Segmentation,
};
pub use picknet::{
    GlobalContext, PickNet3d, PickNet3dConfig, PickOutput, VisiblePickNet, VisiblePickNetConfig,
    with_no_pick_logit,
};

#[cfg(test)]
#[path = "../../tests/common/mod.rs"]
mod test_grid;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::NetsError;
    use crate::weights::{load_model, save_model};
    use burn::module::Module;
    use burn::tensor::{Device, Tensor, TensorData};

    fn small_towel(device: &Device) -> (Tensor<3>, Tensor<3>, crate::layers::GraphEdges) {
        let graph = mesh_graph(4 * 4, &super::test_grid::grid_edges(4, 4), device).unwrap();
        let obs: Vec<f32> = (0..48).map(|i| (i as f32 * 0.37).sin() * 0.05).collect();
        let goal: Vec<f32> = obs.iter().map(|v| v + 0.01).collect();
        let t = |v: Vec<f32>| Tensor::<3>::from_data(TensorData::new(v, [1, 16, 3]), device);
        (t(obs), t(goal), graph)
    }

    #[test]
    fn flownet_round_trips_through_a_file_with_identical_output() {
        let device = Device::default();
        let (obs, goal, graph) = small_towel(&device);
        let config = FlowNet3dConfig::new().with_gat_head_channels(4);
        let model = config.init_seeded(&device, 9).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("flownet.safetensors");
        save_model(&model, &config, &path).unwrap();
        let (loaded, loaded_config) = load_model::<FlowNet3d>(&path, &device).unwrap();
        assert_eq!(loaded_config, config);
        let a: Vec<f32> = model
            .forward(obs.clone(), goal.clone(), &graph)
            .unwrap()
            .into_data()
            .try_to_vec()
            .unwrap();
        let b: Vec<f32> =
            loaded.forward(obs, goal, &graph).unwrap().into_data().try_to_vec().unwrap();
        assert_eq!(a, b);
        // A PickNet3d must not load from a FlowNet3d file.
        assert!(matches!(
            load_model::<PickNet3d>(&path, &device),
            Err(NetsError::WrongModel { .. })
        ));
    }

    #[test]
    fn flownet_configs_without_the_block_kind_read_as_the_full_block() {
        use crate::layers::BlockKind;
        // A config as saved before `transformer` existed: its weights are a full DCP block.
        let old = r#"{"gat_heads":4,"gat_head_channels":4,"attention_heads":4,"mlp_hidden":64,"input_scale":10.0}"#;
        let old: FlowNet3dConfig = serde_json::from_str(old).unwrap();
        assert_eq!(old.transformer, BlockKind::Full);
        assert_eq!(FlowNet3dConfig::new().transformer, BlockKind::Cross);
        let device = Device::default();
        let (obs, goal, graph) = small_towel(&device);
        let model = old.init_seeded(&device, 2).unwrap();
        assert_eq!(model.cross.kind(), BlockKind::Full);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("full.safetensors");
        save_model(&model, &old, &path).unwrap();
        let (loaded, config) = load_model::<FlowNet3d>(&path, &device).unwrap();
        assert_eq!(config, old);
        let out = |m: &FlowNet3d| -> Vec<f32> {
            m.forward(obs.clone(), goal.clone(), &graph).unwrap().into_data().try_to_vec().unwrap()
        };
        assert_eq!(out(&model), out(&loaded));
        // The default (cross) block has no self-attention: fewer parameters.
        let cross_config = FlowNet3dConfig::new().with_gat_head_channels(4);
        let cross = cross_config.init_seeded(&device, 2).unwrap();
        assert!(cross.num_params() < model.num_params());
    }

    #[test]
    fn flownet_configs_without_the_readout_fields_read_as_the_thesis_head() {
        let old = r#"{"gat_heads":4,"gat_head_channels":4,"attention_heads":4,"transformer":"cross","mlp_hidden":64,"input_scale":10.0}"#;
        let old: FlowNet3dConfig = serde_json::from_str(old).unwrap();
        assert_eq!((old.flow_head, old.positional_octaves), (FlowHead::Mlp, Octaves(0)));
        assert_eq!(old.node_degree, NodeDegree(false));
        let new = FlowNet3dConfig::new();
        assert_eq!((new.flow_head, new.positional_octaves), (FlowHead::Mlp, Octaves(0)));
        let new =
            new.with_flow_head(FlowHead::SoftCorrespondence).with_positional_octaves(Octaves(6));
        let text = serde_json::to_string(&new).unwrap();
        assert_eq!(serde_json::from_str::<FlowNet3dConfig>(&text).unwrap(), new);
        let device = Device::default();
        let model = old.init_seeded(&device, 2).unwrap();
        assert!(model.correspondence.is_none());
        assert_eq!(model.gat1.lin.weight.dims()[0], 3);
        // The degree channel widens the first layer by one and changes the flow.
        let with_degree = old.clone().with_node_degree(NodeDegree(true));
        let text = serde_json::to_string(&with_degree).unwrap();
        assert_eq!(serde_json::from_str::<FlowNet3dConfig>(&text).unwrap(), with_degree);
        let degree_model = with_degree.init_seeded(&device, 2).unwrap();
        assert_eq!(degree_model.gat1.lin.weight.dims()[0], 4);
        let graph = mesh_graph(5 * 5, &super::test_grid::grid_edges(5, 5), &device).unwrap();
        let degrees = graph.in_degrees();
        assert_eq!(degrees.len(), 25);
        assert!(degrees[0] < degrees[12], "a corner has fewer neighbours than the centre");
        let ends = |t: &burn::tensor::Tensor<1, burn::tensor::Int>| -> Vec<i64> {
            t.clone().into_data().iter::<i64>().collect()
        };
        let mut counted = vec![0; 25];
        for (s, t) in ends(graph.sources()).into_iter().zip(ends(graph.targets())) {
            if s != t {
                counted[t as usize] += 1;
            }
        }
        assert_eq!(degrees, counted, "the degrees are the edge list's, self-loops not counted");
        let cloud = |salt: f32| {
            let v: Vec<f32> = (0..75).map(|i| (i as f32 * 0.37 + salt).sin() * 0.1).collect();
            Tensor::<3>::from_data(TensorData::new(v, [1, 25, 3]), &device)
        };
        let flow = degree_model.forward(cloud(0.0), cloud(1.0), &graph).unwrap();
        assert_eq!(flow.dims(), [1, 25, 3]);
        assert!(flow.into_data().iter::<f32>().all(f32::is_finite));
    }

    #[test]
    fn untrained_soft_correspondence_is_a_soft_nearest_neighbour() {
        // With the MLP residual silenced, an untrained net's flow is where its attention looks;
        // the positional term makes that the particle's own place, so a goal equal to the
        // observation gets (almost) no flow, where an attention spread over the towel would
        // send every particle towards the centroid (here up to 31 mm).
        let device = Device::default();
        let graph = mesh_graph(8 * 8, &super::test_grid::grid_edges(8, 8), &device).unwrap();
        // The flat towel, centred, as `ClothState::flat` lays it out.
        let (spacing, half) = (0.00625f32, 0.5 * (7.0 * 0.00625f32));
        let at = |k: usize| k as f32 * spacing - half;
        let obs: Vec<f32> = (0..64).flat_map(|k| [at(k % 8), at(k / 8), 0.0]).collect();
        let t =
            |v: &Vec<f32>| Tensor::<3>::from_data(TensorData::new(v.clone(), [1, 64, 3]), &device);
        let soft = FlowNet3dConfig::new()
            .with_flow_head(FlowHead::SoftCorrespondence)
            .with_positional_octaves(Octaves(6));
        let mut model = soft.init_seeded(&device, 5).unwrap();
        let last = model.head.lins.len() - 1;
        let lin = &mut model.head.lins[last];
        lin.weight = burn::module::Param::from_tensor(lin.weight.val().zeros_like());
        if let Some(bias) = lin.bias.as_mut() {
            *bias = burn::module::Param::from_tensor(bias.val().zeros_like());
        }
        let flow: Vec<f32> =
            model.forward(t(&obs), t(&obs), &graph).unwrap().into_data().try_to_vec().unwrap();
        let norms: Vec<f32> = flow
            .chunks_exact(3)
            .map(|f| (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt())
            .collect();
        let mean = norms.iter().sum::<f32>() / norms.len() as f32;
        let max = norms.iter().fold(0.0f32, |a, &b| a.max(b));
        // Edge particles have neighbours on one side only, which pulls them inwards a little.
        assert!(mean < 0.5 * 0.00625 && max < 0.00625, "mean {mean} max {max} m");
        let plain = soft.with_positional_octaves(Octaves(0));
        let mut model = plain.init_seeded(&device, 5).unwrap();
        let lin = &mut model.head.lins[last];
        lin.weight = burn::module::Param::from_tensor(lin.weight.val().zeros_like());
        if let Some(bias) = lin.bias.as_mut() {
            *bias = burn::module::Param::from_tensor(bias.val().zeros_like());
        }
        let flow: Vec<f32> =
            model.forward(t(&obs), t(&obs), &graph).unwrap().into_data().try_to_vec().unwrap();
        let spread =
            flow.chunks_exact(3).map(|f| (f[0] * f[0] + f[1] * f[1]).sqrt()).sum::<f32>() / 64.0;
        assert!(spread > 2.0 * mean, "without the positional term: {spread} m vs {mean} m");
    }

    #[test]
    fn picknet_softmax_output_is_one_distribution_with_a_no_pick_entry() {
        let old = r#"{"in_channels":6,"gat_layers":3,"heads":4,"head_channels":16,"mlp_hidden":64,"input_scale":10.0}"#;
        let old: PickNet3dConfig = serde_json::from_str(old).unwrap();
        assert_eq!(old.output, PickOutput::Sigmoid);
        let device = Device::default();
        let graph = mesh_graph(6 * 6, &super::test_grid::grid_edges(6, 6), &device).unwrap();
        let features: Vec<f32> = (0..36 * 6).map(|i| (i as f32 * 0.61).cos() * 0.05).collect();
        let x = Tensor::<3>::from_data(TensorData::new(features, [1, 36, 6]), &device);
        let net = PickNet3dConfig::picknet1()
            .with_output(PickOutput::Softmax)
            .init_seeded(&device, 3)
            .unwrap();
        let logits: Vec<f32> =
            net.forward(x.clone(), &graph).unwrap().into_data().try_to_vec().unwrap();
        let p: Vec<f32> = net.probabilities(x, &graph).unwrap().into_data().try_to_vec().unwrap();
        let z = 1.0 + logits.iter().map(|l| l.exp()).sum::<f32>();
        for (pi, li) in p.iter().zip(&logits) {
            assert!((pi - li.exp() / z).abs() < 1e-6, "{pi} vs {}", li.exp() / z);
        }
        let mass: f32 = p.iter().sum();
        assert!((mass + 1.0 / z - 1.0).abs() < 1e-5 && mass < 1.0, "{mass}");
        let sigmoid_net = PickNet3dConfig::picknet1().init_seeded(&device, 3).unwrap();
        assert_eq!(sigmoid_net.output(), PickOutput::Sigmoid);
    }

    #[test]
    fn picknet_global_context_reads_as_off_in_old_configs_and_sees_the_whole_towel() {
        let old = r#"{"in_channels":6,"gat_layers":3,"heads":4,"head_channels":16,"mlp_hidden":64,"input_scale":10.0}"#;
        let old: PickNet3dConfig = serde_json::from_str(old).unwrap();
        assert_eq!(old.global_context, GlobalContext(false));
        // On an 8 × 8 towel particle 63 is seven graph hops from particle 0: beyond three GAT
        // layers, so only the pooled context carries a change of its flow to particle 0.
        let device = Device::default();
        let graph = mesh_graph(8 * 8, &super::test_grid::grid_edges(8, 8), &device).unwrap();
        let mut features: Vec<f32> = (0..64 * 6).map(|i| (i as f32 * 0.37).sin() * 0.05).collect();
        let score_of_first = |config: &PickNet3dConfig, f: &[f32]| -> f32 {
            let net = config.init_seeded(&device, 4).unwrap();
            let t = Tensor::<3>::from_data(TensorData::new(f.to_vec(), [1, 64, 6]), &device);
            let s: Vec<f32> = net.forward(t, &graph).unwrap().into_data().try_to_vec().unwrap();
            s[0]
        };
        let global = PickNet3dConfig::picknet1().with_global_context(GlobalContext(true));
        let local = PickNet3dConfig::picknet1();
        let before = [score_of_first(&global, &features), score_of_first(&local, &features)];
        features[63 * 6 + 3] += 0.05;
        let after = [score_of_first(&global, &features), score_of_first(&local, &features)];
        assert_ne!(before[0], after[0]);
        assert_eq!(before[1], after[1]);
    }

    /// The gradients of every FlowNet3d parameter after a backward on a rayon pool of `threads`.
    fn flownet_gradients_on(threads: usize) -> Vec<Vec<f32>> {
        use burn::module::ModuleVisitor;
        use burn::module::Param;
        struct Collect<'a>(&'a burn::tensor::Gradients, Vec<Vec<f32>>);
        impl ModuleVisitor for Collect<'_> {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                if let Some(g) = param.val().grad(self.0) {
                    self.1.push(g.into_data().try_to_vec::<f32>().unwrap());
                }
            }
        }
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let device = Device::default().autodiff();
            let (obs, goal, graph) = small_towel(&device);
            let model = FlowNet3dConfig::new().with_gat_head_channels(4).init_seeded(&device, 3);
            let model = model.unwrap();
            let flow = model.forward(obs, goal, &graph).unwrap();
            let grads = (flow.clone() * flow).sum().backward();
            let mut collect = Collect(&grads, Vec::new());
            model.visit(&mut collect);
            collect.1
        })
    }

    #[test]
    fn flownet_training_gradients_do_not_depend_on_the_thread_count() {
        let serial = flownet_gradients_on(1);
        assert!(serial.len() > 10 && serial.iter().all(|g| g.iter().all(|v| v.is_finite())));
        assert!(serial.iter().any(|g| g.iter().any(|&v| v != 0.0)));
        for _ in 0..3 {
            assert_eq!(serial, flownet_gradients_on(2));
        }
    }

    #[test]
    fn same_seed_same_weights() {
        let device = Device::default();
        let (obs, goal, graph) = small_towel(&device);
        let config = FlowNet3dConfig::new().with_gat_head_channels(4);
        let run = |seed| -> Vec<f32> {
            let model = config.init_seeded(&device, seed).unwrap();
            let out = model.forward(obs.clone(), goal.clone(), &graph).unwrap();
            out.into_data().try_to_vec().unwrap()
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
    }

    #[test]
    fn bad_inputs_are_errors_not_panics() {
        let device = Device::default();
        let (obs, goal, graph) = small_towel(&device);
        let model = FlowNet3dConfig::new().with_gat_head_channels(4).init(&device).unwrap();
        let mut values: Vec<f32> = obs.to_data().try_to_vec().unwrap();
        values[5] = f32::NAN;
        let nan = Tensor::<3>::from_data(TensorData::new(values, [1, 16, 3]), &device);
        assert!(matches!(
            model.forward(nan, goal.clone(), &graph),
            Err(NetsError::NonFinite { index: 5, .. })
        ));
        let short = obs.clone().narrow(1, 0, 8);
        assert!(matches!(
            model.forward(short.clone(), short, &graph),
            Err(NetsError::Shape { .. })
        ));
        let empty = Tensor::<3>::zeros([1, 0, 3], &device);
        assert!(matches!(
            model.forward(empty.clone(), empty, &graph),
            Err(NetsError::Empty { .. })
        ));
        let pick = PickNet3dConfig::picknet2().init(&device).unwrap();
        let six = Tensor::cat(vec![obs.clone(), goal], 2);
        let err = pick.forward(six, &graph).unwrap_err();
        assert!(err.to_string().contains("7"), "{err}");
        assert!(FlowNet3dConfig::new().with_attention_heads(3).init(&device).is_err());
    }

    #[test]
    fn a_visible_pick_net_runs_on_a_knn_graph_of_its_points_and_is_its_own_kind() {
        let device = Device::default();
        let cloud: Vec<nalgebra::Point3<f32>> = (0..30)
            .map(|i| nalgebra::Point3::new((i % 6) as f32 * 0.01, (i / 6) as f32 * 0.01, 0.0))
            .collect();
        // Every point receives from its 4 nearest others and itself.
        let graph = knn_graph(&[cloud.clone(), cloud.clone()], 4, &device).unwrap();
        assert_eq!((graph.num_nodes(), graph.num_edges()), (60, 60 * 5));
        assert!(graph.in_degrees().iter().all(|&d| d == 4));
        assert!(knn_graph(&[cloud[..4].to_vec()], 4, &device).is_err(), "k must be below N");
        assert!(knn_graph(&[], 4, &device).is_err());
        let config = VisiblePickNetConfig::new(
            PickNet3dConfig::picknet1().with_head_channels(4).with_output(PickOutput::Softmax),
        )
        .with_knn(4);
        let net = config.init_seeded(&device, 5).unwrap();
        let g = net.graph(std::slice::from_ref(&cloud), &device).unwrap();
        let features: Vec<f32> =
            cloud.iter().flat_map(|p| [p.x, p.y, p.z, 0.01, 0.0, 0.0]).collect();
        let x = Tensor::<3>::from_data(TensorData::new(features, [1, 30, 6]), &device);
        let p: Vec<f32> =
            net.probabilities(x.clone(), &g).unwrap().into_data().try_to_vec().unwrap();
        assert!(p.iter().sum::<f32>() < 1.0 && p.iter().all(|v| *v > 0.0));
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("picknet1_visible.safetensors");
        save_model(&net, &config, &path).unwrap();
        let (loaded, saved) = load_model::<VisiblePickNet>(&path, &device).unwrap();
        assert_eq!((saved, loaded.knn()), (config, 4));
        let q: Vec<f32> = loaded.probabilities(x, &g).unwrap().into_data().try_to_vec().unwrap();
        assert_eq!(p, q);
        // A mesh-graph PickNet3d file is not a visible one, nor the other way round.
        assert!(matches!(
            load_model::<PickNet3d>(&path, &device),
            Err(NetsError::WrongModel { .. })
        ));
        let mesh_net = PickNet3dConfig::picknet1().init_seeded(&device, 1).unwrap();
        let mesh_path = dir.path().join("picknet1.safetensors");
        save_model(&mesh_net, &PickNet3dConfig::picknet1(), &mesh_path).unwrap();
        assert!(matches!(
            load_model::<VisiblePickNet>(&mesh_path, &device),
            Err(NetsError::WrongModel { .. })
        ));
    }
}
