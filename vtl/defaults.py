"""Every config section's defaults, at the paper's settings.

A run's config has the sections ``data``, ``model``, ``train``, ``evaluation``
and ``distributed``, plus ``seed`` and ``seeds``. The config files in
``configs/`` and the library's own checks (the data loader's field check, the
classification baseline's config) read them from here, so loading a config
imports nothing heavier than ``ml_collections``: no JAX, TFDS or matplotlib.
One comment per field says what reads it.
"""

from __future__ import annotations

import json
import math

import ml_collections
from ml_collections import config_dict

# The paper's preprocessing (Sec. IV-A); `vtl.preprocess` uses the same.
CALIBRATION_STEPS = 50  # 0.5 s at 100 Hz, pressed but not yet stroking
SEQUENCE_LENGTH = 90  # the 900 stroking steps averaged in windows of 10
CROP_SIZE = 200  # pixels of a square crop
NUM_CROPS = 8  # rotated crops per image
AXIS_NAMES = ("x", "y", "z")  # the uSkin's shear x, y and pressure z
# What the proposed model's decoder reconstructs (`preprocess.tactile_target`):
# the paper's normalised sequence, or its envelope, the magnitudes of each
# axis' moving level and spread; each target's channels.
TACTILE_TARGETS = ("sequence", "envelope")
TARGET_CHANNELS = {
    "sequence": AXIS_NAMES,
    "envelope": (tuple(f"{a} level" for a in AXIS_NAMES)
                 + tuple(f"{a} spread" for a in AXIS_NAMES)),
}
# What the reconstruction's training targets average over: each trial's own
# recording (the paper's), or the mean of its material's training trials.
TARGET_AVERAGES = ("trial", "material")
# How the reconstruction loss weighs the target's channels
# (`vtl.ensemble.channel_weights`): each the same (the paper's), or each by
# the inverse of how much its known materials' mean targets differ.
CHANNEL_WEIGHTINGS = ("uniform", "material")

# The image's edge extraction (`preprocess.edge_image`); "grey" extracts
# none, "darkest" is each pixel's darkest colour channel (its whiteness).
EDGE_OPERATORS = ("sobel", "scharr", "laplacian", "canny", "grey", "darkest")


def edge_operators(operator: str) -> tuple[str, ...]:
  """The `EDGE_OPERATORS` of an input's channels, one each: "sobel" is one
  channel, "sobel+grey" two (the Sobel edges and the grey image), in order.

  Raises:
    ValueError: an unknown operator, or one named twice.
  """
  parts = tuple(str(operator).split("+"))
  unknown = [p for p in parts if p not in EDGE_OPERATORS]
  if unknown:
    raise ValueError(f"unknown edge operator {unknown[0]!r} in {operator!r}; "
                     f"choose one of {list(EDGE_OPERATORS)}, or several "
                     "joined by '+' (one input channel each, e.g. "
                     "'sobel+grey')")
  if len(set(parts)) != len(parts):
    raise ValueError(f"edge operator {operator!r} names an operator twice")
  return parts


MODELS = ("visuo_tactile", "classification", "regression")
# How the image encoder's last feature map becomes the latent layer's input
# (`vtl.models.pool_features`): "flatten" (the paper's: every position its
# own weights) or "mean" (each channel's mean over positions: translation
# invariant, a filter bank's texture energies).
ENCODER_POOLINGS = ("flatten", "mean")
# What the latent-space evaluation can score beside the proposed model
# (`vtl.baselines.BASELINES` computes each).
BASELINES = ("classification", "distilled", "pca", "supervised", "texture",
             "untrained")
# Those a run scores unless its config says otherwise: all but the supervised
# ceiling and the distilled encoder, whose cross-validations train folds x
# settings as many networks as the run itself (6 min beside 3 of training
# at 64 px; far more at the paper's 200 px). Name them in
# evaluation.baselines to score them.
DEFAULT_BASELINES = tuple(b for b in BASELINES
                          if b not in ("supervised", "distilled"))
# The ground-truth properties the supervised ceiling (model "regression")
# estimates, and those it fits in log space (strictly positive, spread over
# decades).
SUPERVISED_TARGETS = ("roughness", "hardness", "friction")
SUPERVISED_LOG_TARGETS = ("hardness",)
# What its cross-validation can choose by (`evaluation.supervised_criterion`).
SUPERVISED_CRITERIA = ("rho", "r2")
# What a training batch's images go through (`train.augment`,
# `vtl.ensemble.augment_images`): nothing, or each moved by one of the
# square's 8 symmetries (rotations by 90 degrees and mirror images).
AUGMENTATIONS = ("none", "dihedral")
# What a regression model can fit (`train.regression_target`): the ground
# truth, or a tactile target's principal components (label-free).
# ... or the paper's tactile proxies of the recordings ("proxies",
# `vtl.train.proxy_code`: label-free too), PROXY_CODE_SIZE of them
# (`PROXY_NAMES`).
PROXIES = "proxies"
REGRESSION_TARGETS = ("properties", PROXIES) + TACTILE_TARGETS
# The proxies, each named by the property it stands for.
PROXY_NAMES = ("roughness", "hardness", "friction", "roughness_x_hardness")
PROXY_CODE_SIZE = len(PROXY_NAMES)
# Where the hardness proxy's largest |z| is read (`vtl.properties.paper_proxies`):
# each taxel's, averaged (the paper's), or the whole pad's mean force's.
PROXY_HARDNESS_READINGS = ("taxels", "pad")
# Which of each material's recordings its proxies' code averages
# (`vtl.train.proxy_code`): its training-role trials, or all of them.
PROXY_TRIALS = ("train", "all")
# What the fourth proxy reads (`vtl.properties.paper_proxies`): "product",
# the roughness proxy times the hardness proxy (the paper's), or "range",
# each taxel's detrended z range, averaged: the relief's amplitude under the
# pad (times its stiffness), which the product carried only through the
# taxels' hardness reading.
PROXY_RELIEF_READINGS = ("product", "range")


def proxy_names(relief: str = "product") -> tuple[str, ...]:
  """The proxies' names, in order, with the fourth read as `relief` says
  (`PROXY_RELIEF_READINGS`)."""
  if relief not in PROXY_RELIEF_READINGS:
    raise ValueError(f"relief={relief!r}: choose from {PROXY_RELIEF_READINGS}")
  return PROXY_NAMES if relief == "product" else (*PROXY_NAMES[:3],
                                                  "relief_range")


# What the distilled encoder regresses (`evaluation.distilled_target`): ""
# the principal components of the run's own model.tactile_target, or the
# tactile proxies.
DISTILLED_TARGETS = ("", PROXIES)


def epochs_for_steps(steps: int, num_known: int, train_trials: int,
                     batch_size: int = 15, crops: int = NUM_CROPS) -> int:
  """Epochs that give a member about `steps` optimiser steps (never fewer)
  when it trains on `num_known` materials of `train_trials` trials with
  `crops` crops each: an epoch drops its last incomplete batch, as
  `vtl.ensemble.epoch_batches` does."""
  per_epoch = num_known * train_trials * crops // batch_size
  if per_epoch < 1:
    raise ValueError(f"{num_known} materials x {train_trials} trials x "
                     f"{crops} crops fill no batch of {batch_size}")
  return max(1, math.ceil(steps / per_epoch))


def eval_every_for(epochs: int, evaluations: int) -> int:
  """Epochs between evaluations for about `evaluations` of them in a run of
  `epochs` (at least one an epoch)."""
  return max(1, epochs // evaluations)


def data_config() -> ml_collections.ConfigDict:
  """The data section (`vtl.data.load`)."""
  return ml_collections.ConfigDict(dict(
      # synthetic_vt, synthetic_vt/small, pfn_vt or vt_folder.
      name="synthetic_vt",
      # Where builds are cached; empty: $VTL_DATA_DIR or ~/tensorflow_datasets.
      data_dir="",
      # pfn_vt: where the archive is; vt_folder: the folder. Empty:
      # <data_dir>/downloads/manual.
      manual_dir="",
      # Trials per material that validate and test; the rest train (8/1/1).
      validation_trials=1,
      test_trials=1,
      # Held-out materials: "paper" (1-15 known) or "random" (count seeded
      # partitions with num_known known materials). num_unknown > 0: random
      # splits score one fixed held-out set of that many (unknown_ids and a
      # seeded draw), the known drawn from the rest (`vtl.data.splits`);
      # held_out_sets > 1 shares that many such sets out over the splits
      # (split k holds out set k mod held_out_sets, seeds seed, seed + 1,
      # ...), so the members' interval covers held-out materials too.
      split=dict(kind="paper", count=1, num_known=15, seed=0, num_unknown=0,
                 unknown_ids=(), held_out_sets=1),
      # Image augmentation: rotated crops per trial (paper: 8 of 200x200),
      # area-resampled to `resize` pixels if not 0 (a smaller network input
      # with the same field of view).
      crops=dict(num_crops=NUM_CROPS, size=CROP_SIZE, max_rotation=180.0,
                 resize=0, seed=0),
      # Edge extraction (`preprocess.edge_maps`): sobel, scharr, laplacian,
      # canny, grey (no edges: the relative brightness) or darkest (each
      # pixel's darkest colour channel on the grey's scale), or several
      # joined by "+", one input channel each ("sobel+grey";
      # model.image_channels must match); scale None: each operator's default.
      edges=dict(operator="sobel", blur_sigma=1.0,
                 scale=config_dict.placeholder(float),
                 canny_thresholds=(40.0, 120.0)),
      # Tactile: calibration steps and resampled length.
      tactile=dict(calibration_steps=CALIBRATION_STEPS,
                   length=SEQUENCE_LENGTH),
  ))


def model_config(name: str = "visuo_tactile") -> ml_collections.ConfigDict:
  """The model section: every field of model `name` (`vtl.models.MODELS`,
  whose attributes document them) at the paper's value."""
  common = dict(image_size=CROP_SIZE, image_channels=1,
                encoder_channels=(32, 32, 32, 32),
                encoder_pooling="flatten", encoder_highlights=False,
                taxel_layout=(4, 4), latent_dim=4, compute_dtype="float32")
  if name == "visuo_tactile":  # Table I
    fields = dict(common, latent_activation="relu",
                  decoder_channels=(32, 32, 32), tactile_target="sequence")
  elif name == "regression":  # Table I's encoder, a property head
    fields = dict(common, latent_activation="relu",
                  num_targets=len(SUPERVISED_TARGETS))
  elif name == "classification":  # Table II
    fields = dict(common, latent_activation="tanh",
                  tactile_channels=(32, 32, 32, 32),
                  sequence_length=SEQUENCE_LENGTH, feature_dim=10,
                  num_classes=15)
  else:
    raise ValueError(f"unknown model {name!r}; choose one of {list(MODELS)}")
  return ml_collections.ConfigDict({"name": name, **fields})


def train_config() -> ml_collections.ConfigDict:
  """The train section (`vtl.train`)."""
  return ml_collections.ConfigDict(dict(
      epochs=100,
      batch_size=15,
      learning_rate=1e-3,
      # The learning rate over the run (`vtl.ensemble.learning_rate_scale`):
      # "constant" (the paper's) or "cosine", a linear warm-up from 0 over
      # warmup_steps optimiser steps, then a cosine decay to 0 at the run's
      # last step (train.epochs x the steps of an epoch).
      lr_schedule="constant",
      warmup_steps=0,
      # Weight of a penalty on correlated latent units (`ensemble.decorrelation`);
      # 0 in the paper.
      latent_decorrelation=0.0,
      # Weight of the reconstruction's amplitude-spectrum error
      # (`ensemble.spectral_mse`); 0 in the paper.
      spectral_loss=0.0,
      # The reconstruction's training target (`ensemble.Reconstruction`):
      # "trial", each sample's own recording (the paper's), or "material",
      # the mean of its material's training trials' targets (the decoder's
      # model.tactile_target), so a trial's noise (its plate tilt, relief
      # phase) is nothing to fit. Evaluation losses score each trial's own.
      target_average="trial",
      # How the reconstruction loss weighs the target's channels: "uniform"
      # (the paper's: every channel's squared error counts the same) or
      # "material" (each member divides a channel's squared error by the
      # variance of its known materials' mean targets in that channel, so the
      # pressure, whose materials differ a tenth as much as the shear's
      # level, counts as much; `ensemble.channel_weights`).
      channel_weighting="uniform",
      # What a regression model (model.name "regression") fits: "properties"
      # (the ground truth `SUPERVISED_TARGETS`: the supervised ceiling) or a
      # tactile target's name (no labels: the first model.num_targets
      # principal components of the known materials' mean target, each
      # channel weighted as channel_weighting says; the distilled baseline;
      # `vtl.train.split_regression_targets`).
      regression_target="properties",
      # For a tactile target: standardise each principal component (True),
      # or divide all by the first's spread (False: the squared error weighs
      # them as the target's reconstruction error does).
      regression_whiten=True,
      # And build it from these of the target's channels only
      # (`TARGET_CHANNELS`' names; empty: all); for "proxies", these of
      # the proxies (`PROXY_NAMES`).
      regression_channels=(),
      # The weight of each target's squared error (empty: all 1), one per
      # target in their order: each standardised target is scaled by the
      # square root of its weight, so a probe or a rank of the estimates
      # reads the same scale-free code. The distilled encoder's
      # (`evaluation.distilled_proxy_weights`); the ceiling's are all 1.
      regression_weights=(),
      # For "proxies": where the hardness proxy's largest |z| is read
      # (`PROXY_HARDNESS_READINGS`), which of each material's recordings
      # the code averages (`PROXY_TRIALS`) and what its fourth proxy reads
      # (`PROXY_RELIEF_READINGS`; `vtl.train.proxy_code`).
      regression_proxy_hardness="taxels",
      regression_proxy_trials="train",
      regression_proxy_relief="product",
      # What each training batch's images go through first (`AUGMENTATIONS`):
      # "none" (the paper's) or "dihedral", each crop turned by a multiple
      # of 90 degrees and mirrored or not, at random (seeded per member,
      # epoch and step). Evaluation and inference see the crops as they are.
      augment="none",
      # Another stream of every member's keys (initialisation, batch order,
      # augmentation; `train.make_members`): 0, the run's own; k > 0 folds k
      # into the base key, so the same members train again from elsewhere
      # (the regression baselines' refits, evaluation.supervised_refits).
      key_stream=0,
      # Evaluate (and keep each member's best) every this many epochs.
      eval_every=1,
      # Save the whole ensemble every this many epochs, and at the end.
      checkpoint_every=5,
      keep_checkpoints=3,
      # Samples per evaluation chunk, and members computed together (0: all);
      # both bound memory, neither changes results. The layers run fastest
      # one member at a time (vmapped, XLA's convolutions become grouped
      # ones, 2-3x slower per member).
      eval_chunk=15,
      member_group=1,
  ))


def evaluation_config() -> ml_collections.ConfigDict:
  """The evaluation section (`vtl.evaluate`)."""
  return ml_collections.ConfigDict(dict(
      # Evaluate the latent space after training in the main job.
      run=True,
      # Baselines scored beside the run's model, a subset of `BASELINES`.
      baselines=DEFAULT_BASELINES,
      # Epochs of the classification baseline; 0: the run's train.epochs.
      classification_epochs=0,
      # Its batch size (the paper's: 96).
      classification_batch_size=96,
      # The supervised ceiling (`supervised_config`): candidate Adam(W)
      # learning rates and decoupled weight decays, chosen with the epoch by
      # leave-materials-out cross-validation in this many folds of each
      # member's known materials; epochs at most (0: the run's
      # train.epochs; never fewer).
      supervised_learning_rates=(1e-3, 3e-3),
      supervised_weight_decays=(0.0, 0.1),
      supervised_folds=3,
      supervised_epochs=0,
      # What the cross-validation chooses by: "rho", the out-of-fold
      # Spearman rho of each held-out fold material's mean estimate (what
      # the ceiling is scored by on the held-out materials; its folds keep a
      # checkpoint of every epoch for it), or "r2", the out-of-fold R^2.
      supervised_criterion="rho",
      # What the ceiling's and the distilled encoder's training batches go
      # through (`train.augment`), the same for both so their gap stays fair;
      # their own, whatever the proposed model's train.augment is.
      supervised_augment="none",
      # How many times each is refitted on all known materials at the
      # setting its cross-validation chose, each refit on its own keys
      # (`train.key_stream`), their estimates averaged (`baselines.refit`):
      # 1, one model; more, a seed ensemble, whose estimates vary less with
      # where training started. The same for both, so their gap stays fair.
      supervised_refits=1,
      # The distilled encoder's code (`vtl.baselines.distilled`): each
      # principal component standardised (True), or all scaled by the
      # first's spread (`train.regression_whiten`).
      distilled_whiten=True,
      # How many principal components it regresses from its 4 units: 0
      # takes model.latent_dim, one unit a component; more makes its head
      # a linear decoder from the 4 units onto that many components, whose
      # bottleneck keeps what the images predict of them (unwhitened, the
      # squared error weighs them as the target's reconstruction does).
      distilled_components=0,
      # The channels of the target its code is built from (names of
      # `TARGET_CHANNELS`; empty: all), e.g. the pressure's and the lateral
      # shear's without the stroke's shear, where friction is, which the
      # images do not show (`train.regression_channels`).
      distilled_channels=(),
      # What its code is (`DISTILLED_TARGETS`): "" (the principal components
      # above) or "proxies", the paper's four tactile proxies of each known
      # material's recordings (z oscillations, largest |z|, largest |y| and
      # their product; log1p, standardised; `vtl.train.proxy_code`),
      # magnitudes of the signal where the components are its directions.
      # Label-free either way; distilled_components, distilled_whiten and
      # distilled_channels shape the components only.
      distilled_target="",
      # Which of the proxies the proxies' code keeps (`PROXY_NAMES`; empty:
      # all four), e.g. ("friction",) alone: one unit that the others do
      # not share the encoder with.
      distilled_proxies=(),
      # The weight of each kept proxy's squared error in its loss (empty: all
      # 1; `train.regression_weights`), e.g. (1, 1, 4, 1): the friction
      # proxy counts four times as much, so the encoder spends more of what
      # it learns on what predicts it. Label-free: the weights are chosen,
      # the proxies are the recordings'.
      distilled_proxy_weights=(),
      # Where its hardness proxy's largest |z| is read: "taxels", each
      # taxel's, averaged (the paper's), or "pad", that of the taxels'
      # mean, the pad's pressing force, which the relief under each taxel
      # and its drift move less (`PROXY_HARDNESS_READINGS`).
      distilled_proxy_hardness="taxels",
      # Which of each known material's recordings its proxies average:
      # "train", its training-role trials, or "all" of them (`PROXY_TRIALS`;
      # still no labels, and the folds of its cross-validation are
      # materials, not trials).
      distilled_proxy_trials="train",
      # What its fourth proxy reads: "product", roughness times hardness
      # (the paper's), or "range", each taxel's detrended z range averaged,
      # the relief's amplitude under the pad (`PROXY_RELIEF_READINGS`; its
      # name in distilled_proxies: "relief_range").
      distilled_proxy_relief="product",
      # What its cross-validation chooses by: "r2", the out-of-fold R^2 of
      # the code (no labels), or "rho", the out-of-fold Spearman rho of a
      # ridge probe from its estimates onto the properties, fitted on the
      # fold's training materials (labels of known materials choose).
      distilled_criterion="r2",
      # The texture baseline's features (`vtl.baselines.crop_texture`): the
      # spectrum and orientation statistics alone (False), or with each
      # channel's highlights too (True; `preprocess.highlight_features`:
      # what stands above the crop's local level, the bright specks of a
      # glossy surface). Also the features launch/held_out_sets.py,
      # choose_code.py and parameter_effect.py compute.
      texture_highlights=False,
      # Candidate L2 penalties of the ridge probe on standardised latents;
      # each member and property takes the one with the least leave-one-out
      # error on its known materials.
      probe_alphas=(0.01, 0.1, 1.0, 10.0, 100.0),
      # Permutations of the unknown materials' values behind each score's
      # chance level and p-value, and their seed.
      permutations=1000,
      permutation_seed=0,
      # Retrieval: hit if the nearest known material in latent space is among
      # this many nearest in property space.
      retrieval_k=3,
      # Write plots/*.png.
      plots=True,
  ))


def distributed_config() -> ml_collections.ConfigDict:
  """The distributed section (`vtl.distributed`): where a run executes, not
  what it computes."""
  return ml_collections.ConfigDict(dict(
      # host:port of process 0's coordinator; empty: $JAX_COORDINATOR_ADDRESS,
      # a Slurm step of several tasks, or else a single process.
      coordinator_address="",
      # Processes in the run (0: from the environment) and this one's index
      # in [0, num_processes) (-1: from the environment).
      num_processes=0,
      process_id=-1,
      # How CPU devices of different processes exchange data: "gloo" or "mpi".
      cpu_collectives="gloo",
  ))


def run_config() -> ml_collections.ConfigDict:
  """A whole run's config: the paper's settings on the simulated data, one
  model on the paper's split."""
  config = ml_collections.ConfigDict()
  # Base seed: member (seed s, split k) folds s and k into it.
  config.seed = 0
  # Models per held-out-material split; the ensemble is seeds x splits.
  config.seeds = 1
  config.model = model_config("visuo_tactile")
  config.data = data_config()
  config.train = train_config()
  # After training: the latent space against the baselines (vtl.evaluate).
  config.evaluation = evaluation_config()
  # Where it runs: the processes of a multi-host run (vtl.distributed).
  config.distributed = distributed_config()
  return config


def _baseline_model(config: ml_collections.ConfigDict, name: str
                    ) -> tuple[ml_collections.ConfigDict,
                               ml_collections.ConfigDict]:
  """A copy of `config` (through JSON, as a run's config.json holds it:
  tuples become lists) whose model is `name` with the same input size and
  channels, encoder (its pooling and highlight path too), taxel layout and
  compute dtype as its model; and that model."""
  config = ml_collections.ConfigDict(json.loads(json.dumps(config.to_dict())))
  proposed = config.model
  config.model = model_config(name)
  config.model.update(image_size=proposed.image_size,
                      image_channels=proposed.get("image_channels", 1),
                      encoder_channels=proposed.encoder_channels,
                      encoder_pooling=proposed.get("encoder_pooling",
                                                   "flatten"),
                      encoder_highlights=proposed.get("encoder_highlights",
                                                      False),
                      taxel_layout=proposed.taxel_layout,
                      compute_dtype=proposed.compute_dtype)
  return config, proposed


def classification_config(config: ml_collections.ConfigDict
                          ) -> ml_collections.ConfigDict:
  """The paper's classification network trained on `config`'s data and members.

  The same seeds, splits, crops and encoder size, so every comparison is
  seed-for-seed and split-for-split; batch `evaluation.classification_batch_size`
  (the paper's 96). It evaluates its own latent space without baselines.
  """
  config, proposed = _baseline_model(config, "classification")
  config.model.update(tactile_channels=proposed.encoder_channels,
                      num_classes=config.data.split.num_known)
  parent = config.evaluation
  config.train.batch_size = parent.classification_batch_size
  if parent.classification_epochs:
    config.train.epochs = parent.classification_epochs
  # Its own evaluation: defaults, so the parent's evaluation settings (which
  # do not change this training) never make its workdir refuse a resume.
  config.evaluation = evaluation_config()
  config.evaluation.baselines = ()
  return config


def supervised_config(config: ml_collections.ConfigDict,
                      learning_rate: float | None = None,
                      weight_decay: float = 0.0,
                      epochs: int | None = None,
                      target: str = "properties"
                      ) -> ml_collections.ConfigDict:
  """The supervised ceiling trained on `config`'s data and members, or
  (`target` a tactile target's name, or "proxies") the distilled encoder.

  Model "regression": the proposed model's image encoder (the same sizes)
  with a head onto `SUPERVISED_TARGETS` (`target` "properties"), or onto
  the first evaluation.distilled_components (0: model.latent_dim)
  principal components of the known materials' mean `target`
  (`train.regression_target`, weighted by `config`'s
  train.channel_weighting): the tactile code the proposed model's decoder
  can at best reconstruct, regressed directly, no labels; or ("proxies")
  onto the PROXY_CODE_SIZE tactile proxies of the known materials'
  recordings (`vtl.train.proxy_code`), also no labels. The same seeds,
  splits, crops and batch size as `config`, so an epoch is as many steps as
  the proposed model's. Optimiser AdamW at `learning_rate` (None:
  `config`'s) and decoupled `weight_decay`, for `epochs` (None: the largest the
  cross-validation tries, `evaluation.supervised_epochs` or the run's,
  whichever is more), at a constant rate: the cross-validation chooses the
  epoch to stop at, which a schedule over the refit's own epochs would
  move. Evaluated every epoch when `epochs` is None (the cross-validation),
  else after the last (the refit); no baselines of its own.
  """
  config, proposed = _baseline_model(config, "regression")
  parent = config.evaluation
  config.model.update(latent_dim=proposed.latent_dim,
                      latent_activation=proposed.latent_activation)
  proxies = tuple(parent.get("distilled_proxies", ()))
  if target == PROXIES:
    config.model.num_targets = len(proxies) or PROXY_CODE_SIZE
  elif target != "properties":
    config.model.num_targets = (int(parent.get("distilled_components", 0))
                                or proposed.latent_dim)
  # Every field its targets read, set: a run written before a field existed
  # trained as its default says. The distilled encoder's whitening is its
  # own; the ceiling's config (and so its resumable workdir) never follows it.
  config.train.update(
      regression_target=target,
      regression_whiten=(target in ("properties", PROXIES)
                         or bool(parent.get("distilled_whiten", True))),
      regression_channels=(() if target == "properties" else proxies
                           if target == PROXIES
                           else tuple(parent.get("distilled_channels", ()))),
      regression_weights=(tuple(parent.get("distilled_proxy_weights", ()))
                          if target == PROXIES else ()),
      regression_proxy_hardness=(parent.get("distilled_proxy_hardness",
                                            "taxels")
                                 if target == PROXIES else "taxels"),
      regression_proxy_trials=(parent.get("distilled_proxy_trials", "train")
                               if target == PROXIES else "train"),
      regression_proxy_relief=(parent.get("distilled_proxy_relief",
                                          "product")
                               if target == PROXIES else "product"),
      channel_weighting=config.train.get("channel_weighting", "uniform"),
      augment=parent.get("supervised_augment", "none"))
  if learning_rate is not None:
    config.train.learning_rate = learning_rate
  config.train.weight_decay = weight_decay
  config.train.epochs = (max(parent.supervised_epochs, config.train.epochs)
                         if epochs is None else epochs)
  # The cross-validation scores every epoch; the refit's parameters after
  # its last epoch are the ceiling's, so it is evaluated only then.
  config.train.update(latent_decorrelation=0.0, spectral_loss=0.0,
                      eval_every=1 if epochs is None else config.train.epochs,
                      lr_schedule="constant", warmup_steps=0)
  config.evaluation = evaluation_config()
  config.evaluation.baselines = ()
  return config
