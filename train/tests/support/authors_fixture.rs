//! Reading a folder in the layout of `bench/authors/make_train_fixtures.py` (their modules'
//! state dicts, the intention templates, `steps.pt` with the batches and what PyTorch computed
//! of them): shared by the step-for-step test (`tests/authors_train.rs`) and the training
//! benchmark against PyTorch (`examples/authors_bench.rs`, `bench/train/authors.sh`).
#![allow(dead_code)] // each user reads only part of it

use burn::optim::{AdamConfig, ModuleOptimizer};
use burn::prelude::*;
use rhp_model::Batch;
use rhp_model::authors::batch::AuthorsBatch;
use rhp_model::authors::model::CLIP_NORM;
use rhp_model::authors::net::{AuthorsInput, AuthorsNet};
use rhp_model::authors::state_dict::StateDict;
use rhp_model::authors::templates::Templates;
use rhp_model::authors::{AuthorsDataset, FEATURES};
use rhp_model::loss::LossConfig;
use rhp_train::training::Step;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Their initial learning rate, with which the fixtures' first epoch is trained.
pub const THEIR_LR: f64 = 5e-4;

/// Their optimiser as one Adam over all parameters (betas 0.9 / 0.999, eps 1e-8): their three
/// optimisers share every setting and Adam is element-wise, so they take the same steps.
pub fn their_adam() -> ModuleOptimizer {
    AdamConfig::new().with_epsilon(1e-8).init()
}

/// A step of their first epoch: [`THEIR_LR`], each module clipped to a global norm of
/// [`CLIP_NORM`] on its own.
pub fn their_first_epoch_step(weights: &LossConfig) -> Step<'_> {
    Step {
        lr: THEIR_LR,
        loss: weights,
        epoch: 0,
        clip: Some(f64::from(CLIP_NORM)),
    }
}

/// The committed fixture folder of `ds`.
pub fn fixture(ds: AuthorsDataset) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/authors_train")
        .join(ds.folder())
}

/// A tensor of a fixture: shape and values.
pub type Stored = (Vec<usize>, Vec<f64>);

/// Every tensor of a torch.save'd dict, any dtype, as (shape, f64 values).
pub fn read_all(path: &Path) -> BTreeMap<String, Stored> {
    use pytorch_reader::DType;
    let r = pytorch_reader::PytorchReader::new(path).unwrap();
    let mut out = BTreeMap::new();
    for (name, t) in r.tensors() {
        let b = t.read().unwrap();
        let v: Vec<f64> = match t.dtype() {
            DType::F32 => b
                .chunks_exact(4)
                .map(|c| f32::from_ne_bytes(c.try_into().unwrap()) as f64)
                .collect(),
            DType::F64 => b
                .chunks_exact(8)
                .map(|c| f64::from_ne_bytes(c.try_into().unwrap()))
                .collect(),
            DType::I64 => b
                .chunks_exact(8)
                .map(|c| i64::from_ne_bytes(c.try_into().unwrap()) as f64)
                .collect(),
            other => panic!("{name}: dtype {other:?}"),
        };
        out.insert(name.clone(), (t.shape().to_vec(), v));
    }
    out
}

/// A fixture folder, read.
pub struct Fixture {
    /// The configuration.
    pub ds: AuthorsDataset,
    /// The folder.
    pub dir: PathBuf,
    /// Every tensor of `steps.pt`.
    pub steps: BTreeMap<String, Stored>,
}

impl Fixture {
    /// The committed fixture of `ds`.
    pub fn load(ds: AuthorsDataset) -> Self {
        Self::at(ds, fixture(ds))
    }

    /// The folder `dir`, of configuration `ds`.
    pub fn at(ds: AuthorsDataset, dir: PathBuf) -> Self {
        let steps = read_all(&dir.join("steps.pt"));
        Self { ds, dir, steps }
    }

    /// The tensor `key` of `steps.pt`.
    pub fn get(&self, key: &str) -> &Stored {
        self.steps
            .get(key)
            .unwrap_or_else(|| panic!("{key} not in steps.pt"))
    }

    /// The first value of `key`.
    pub fn scalar(&self, key: &str) -> f64 {
        self.get(key).1[0]
    }

    /// The values of `key` as f32.
    pub fn f32s(&self, key: &str) -> Vec<f32> {
        self.get(key).1.iter().map(|v| *v as f32).collect()
    }

    /// The network of the `init_*` (or `final_*`) state dicts.
    pub fn net(&self, which: &str, dev: &Device) -> AuthorsNet {
        let sd = |m: &str| StateDict::read(&self.dir.join(format!("{which}_{m}.tar"))).unwrap();
        let templates = Templates::read(self.ds, &self.dir).unwrap();
        AuthorsNet::from_state_dicts(self.ds, sd("gda"), sd("f"), sd("g"), &templates, dev).unwrap()
    }

    /// Step `s`'s batch: their inputs and targets in a `Batch` (whose own fields, which their
    /// network does not read, are a generated stand-in).
    pub fn batch(&self, s: usize, dev: &Device) -> Batch {
        let k = |name: &str| format!("s{s}.{name}");
        let grid_shape = self.get(&k("grid_feature")).0.clone();
        let (b, n) = (grid_shape[0], grid_shape[1]);
        let t = |name: &str, shape: Vec<usize>| {
            Tensor::<1>::from_data(
                TensorData::new(self.f32s(&k(name)), [shape.iter().product::<usize>()]),
                dev,
            )
        };
        let ego = self.get(&k("ego_current")).1.clone();
        let direction: Vec<i64> = match self.ds {
            AuthorsDataset::HighD => (0..b).map(|i| ego[i * 3 + 2] as i64).collect(),
            AuthorsDataset::Shrp2 => vec![0; b],
        };
        // foe_future [B, N, 6, 8]: the targets are indices 1..5, channels 0..4.
        let foe = t("foe_future", vec![b, n, 6, 8])
            .reshape([b, n, 6, 8])
            .narrow(2, 1, 5)
            .narrow(3, 0, 4);
        let identity: Vec<f32> = (0..b).flat_map(|_| [1.0, 0.0, 0.0, 1.0]).collect();
        let authors = AuthorsBatch {
            input: AuthorsInput {
                grid: t("grid_feature", grid_shape.clone()).reshape([b, n, 16, FEATURES]),
                adj: t("adj", vec![b, n]).reshape([b, n]),
                direction: Tensor::from_data(TensorData::new(direction, [b]), dev),
            },
            fut: t("fut", vec![b, 25, 2]).reshape([b, 25, 2]),
            v_fut: t("v_fut", vec![b, 25, 2]).reshape([b, 25, 2]),
            mask: t("mask", vec![b, 25]).reshape([b, 25]),
            foe_future: foe,
            to_agent: Tensor::from_data(TensorData::new(identity, [b, 2, 2]), dev),
        };
        let mut batch = rhp_model::synthetic::batch(b, 3, 6, s as u64, dev);
        batch.authors = Some(authors);
        batch
    }
}
