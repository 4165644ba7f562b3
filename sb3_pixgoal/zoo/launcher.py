"""
rl-zoo3 launcher for ContrastiveTD3: ``python -m sb3_pixgoal.zoo train|enjoy [rl-zoo3 flags]``.

rl-zoo3 builds ``--algo ... choices=list(ALGOS)`` before it imports ``--gym-packages``, so a plugin algorithm can
never be named on its stock command line. This launcher adds ``contrastive_td3`` to ``rl_zoo3.ALGOS`` (and its
Optuna sampler to ``HYPERPARAMS_SAMPLER``), fills in the flags this package always needs, and then runs rl-zoo3's
own ``train()`` / ``enjoy()``, so every zoo flag (``--optimize --storage --study-name``, ``-params``, ...) works.
"""

import argparse
import contextlib
import functools
import importlib
import os
import random
import sys
import time
from typing import Any

import gymnasium as gym
import yaml

import sb3_pixgoal.envs  # noqa: F401  (registers the PixelGoal* envs; sets MUJOCO_GL before mujoco loads)
from sb3_pixgoal.training.allocator import reuse_freed_memory
from sb3_pixgoal.training.callbacks import GoalSuccessEvalCallback, evaluation_due
from sb3_pixgoal.training.checkpoints import existing_file, read_json, record_name
from sb3_pixgoal.training.run import Run

try:
    import rl_zoo3
    import rl_zoo3.train
    from rl_zoo3 import hyperparams_opt
    from rl_zoo3.exp_manager import ExperimentManager
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecEnv
except ImportError as error:  # pragma: no cover - depends on the install
    raise ImportError("sb3_pixgoal.zoo needs rl-zoo3 and optuna: pip install 'sb3_pixgoal[zoo]'") from error

from sb3_pixgoal.contrastive_td3 import ContrastiveTD3
from sb3_pixgoal.zoo.config import apply_zoo_action_noise, entry_values, find_zoo_config, read_zoo_config
from sb3_pixgoal.zoo.sampler import convert_contrastive_td3_params, sample_contrastive_td3_params

#: Name of the algorithm in rl-zoo3 (``--algo``, log folder ``<log-folder>/contrastive_td3/``).
ALGO_NAME = "contrastive_td3"
#: Module that registers the envs, passed as ``--gym-packages``.
GYM_PACKAGE = "sb3_pixgoal.envs"
COMMANDS = ("train", "enjoy")


class PixGoalExperimentManager(ExperimentManager):
    """
    rl-zoo3's ``ExperimentManager``, with ``lin_`` schedules for every learning rate of ContrastiveTD3, the YAML's
    ``env_kwargs`` (and ``-params env_kwargs:...``) reaching the evaluation env too, and the package's checkpoints.

    rl-zoo3 2.9 gives its eval env only ``--env-kwargs`` / ``--eval-env-kwargs`` from the command line, so a config
    with ``image_size: 36`` would be trained at 36 px and evaluated (and Optuna trials scored) at the default 64 px,
    which fails at the first evaluation.
    """

    def _preprocess_hyperparams(self, hyperparams: dict[str, Any]) -> tuple[dict[str, Any], Any, list[BaseCallback], Any]:
        # rl-zoo3 reads lin_<value> for learning_rate only; the policy has two more learning rates.
        from sb3_pixgoal.zoo.config import parse_policy_schedules

        if self.algo == ALGO_NAME:  # checked, with its numbers read as sb3-pixgoal train reads them (2e2 is 200)
            where = f"{self.config}: {self.env_name.gym_id}"
            hyperparams = entry_values(hyperparams, where, tuple(self.custom_hyperparams or ()))
        processed = super()._preprocess_hyperparams(hyperparams)
        if isinstance(processed[0].get("policy_kwargs"), dict):
            processed[0]["policy_kwargs"] = parse_policy_schedules(processed[0]["policy_kwargs"])
        if self._eval_env_kwargs_args is None:
            self.eval_env_kwargs = self.env_kwargs
        return processed

    def _preprocess_action_noise(
        self, hyperparams: dict[str, Any], saved_hyperparams: dict[str, Any], env: VecEnv
    ) -> dict[str, Any]:
        # The package's reader, so that rl_zoo3.train also takes DrQ-v2's linear(initial,final,steps) noise_std.
        if isinstance(env.action_space, gym.spaces.Box):
            self.n_actions = env.action_space.shape[0]
        return apply_zoo_action_noise(hyperparams, env.action_space)

    def hyperparameters_optimization(self) -> None:
        # rl-zoo3 replaces a configured dict by a sampled one: give the sampler the configured policy_kwargs to update.
        configured = self._hyperparams.get("policy_kwargs") or {}
        sampler = functools.partial(sample_contrastive_td3_params, policy_kwargs=configured)
        hyperparams_opt.HYPERPARAMS_SAMPLER[ALGO_NAME] = sampler
        try:
            super().hyperparameters_optimization()
        finally:
            hyperparams_opt.HYPERPARAMS_SAMPLER[ALGO_NAME] = sample_contrastive_td3_params

    def create_callbacks(self) -> None:
        """
        rl-zoo3's callbacks, with its ``--save-freq`` checkpoint (the model alone) replaced by the package's
        (:meth:`~sb3_pixgoal.training.run.Run.callbacks`): model and replay buffer, written atomically in
        ``<run folder>/checkpoints``, so that ``--trained-agent`` on one of them resumes the run with its buffer.
        """
        save_freq, self.save_freq = self.save_freq, 0
        super().create_callbacks()
        self.save_freq = save_freq
        if save_freq > 0:
            checkpoints, _ = Run(self.save_path, ContrastiveTD3).callbacks(max(save_freq // self.n_envs, 1))
            self.callbacks += checkpoints

    def learn(self, model: BaseAlgorithm) -> None:
        """
        rl-zoo3's training, with the run folder held by this process (:meth:`~sb3_pixgoal.training.run.Run.held`)
        until the trained model is saved (:meth:`save_trained_model`), so that no other run writes into it meanwhile.

        :param model: The model to train.
        """
        self._held = contextlib.ExitStack()
        self._held.enter_context(Run(self.save_path, ContrastiveTD3).held())
        try:
            super().learn(model)
        except BaseException:
            self._held.close()
            raise

    def save_trained_model(self, model: BaseAlgorithm) -> None:
        """
        rl-zoo3's final save, then the run folder's lock released.

        :param model: The trained model.
        """
        try:
            super().save_trained_model(model)
        finally:
            held = getattr(self, "_held", None)
            if held is not None:
                held.close()

    def _load_pretrained_agent(self, hyperparams: dict[str, Any], env: VecEnv) -> BaseAlgorithm:
        # rl-zoo3 restores a replay_buffer.pkl beside the model; a package checkpoint names its own in its record.
        model = super()._load_pretrained_agent(hyperparams, env)
        folder = os.path.dirname(self.trained_agent)
        record_path = os.path.join(folder, record_name(os.path.basename(self.trained_agent)))
        if os.path.isfile(record_path):
            # The checkpoint module's readers: a corrupt record or a missing buffer is named as such.
            replay_buffer = read_json(record_path).get("replay_buffer")
            if replay_buffer is not None:
                print(f"Loading the replay buffer of the checkpoint ({replay_buffer})")
                model.load_replay_buffer(existing_file(folder, replay_buffer))
        return model


def register_zoo() -> None:
    """
    Add ``contrastive_td3`` to rl-zoo3's algorithm registry, Optuna sampler and trial converter, and make
    ``rl_zoo3.train`` use :class:`PixGoalExperimentManager` (idempotent).
    """
    # Same dict objects as the ones train.py, enjoy.py and exp_manager.py imported by name
    rl_zoo3.ALGOS[ALGO_NAME] = ContrastiveTD3
    hyperparams_opt.HYPERPARAMS_SAMPLER[ALGO_NAME] = sample_contrastive_td3_params
    hyperparams_opt.HYPERPARAMS_CONVERTER[ALGO_NAME] = convert_contrastive_td3_params
    # train() looks the class up in its module at call time
    rl_zoo3.train.ExperimentManager = PixGoalExperimentManager  # type: ignore[misc]


def _has_option(argv: list[str], short: tuple[str, ...], long: str) -> bool:
    """
    :param argv: Command line arguments
    :param short: Exact spellings of the option (e.g. ``-conf``)
    :param long: Its long spelling; argparse also accepts unambiguous prefixes and ``--opt=value``
    :return: Whether the option is present
    """
    for arg in argv:
        name = arg.split("=", 1)[0]
        if name in short or (name.startswith("--") and len(name) > 3 and long.startswith(name)):
            return True
    return False


def with_defaults(command: str, argv: list[str]) -> list[str]:
    """
    Fill in the flags rl-zoo3 needs for this package when they are absent: ``--algo contrastive_td3``,
    ``--gym-packages sb3_pixgoal.envs``, for ``train`` the shipped ``-conf``, and for ``enjoy`` ``-f logs``
    (train's default log folder; enjoy's own default would try the Hugging Face hub).

    :param command: ``train`` or ``enjoy``
    :param argv: The user's rl-zoo3 arguments
    :return: The arguments to hand to rl-zoo3
    """
    defaults: list[str] = []
    if not _has_option(argv, (), "--algo"):
        defaults += ["--algo", ALGO_NAME]
    if not _has_option(argv, (), "--gym-packages"):
        defaults += ["--gym-packages", GYM_PACKAGE]
    if command == "train" and not _has_option(argv, ("-conf",), "--conf-file"):
        defaults += ["-conf", find_zoo_config()]
    if command == "enjoy" and not _has_option(argv, ("-f",), "--folder"):
        defaults += ["-f", "logs"]
    # In front: the user's last option may take several values (nargs="+")
    return defaults + list(argv)


def _option_value(argv: list[str], long: str) -> str | None:
    """
    :return: The value of ``long`` (``--opt value`` or ``--opt=value``), None if absent
    """
    for i, arg in enumerate(argv):
        if arg == long and i + 1 < len(argv):
            return argv[i + 1]
        if arg.startswith(long + "="):
            return arg.split("=", 1)[1]
    return None


def ensure_study(storage: str, study_name: str, n_tries: int = 10) -> None:
    """
    Create the Optuna study in a shared RDB storage before rl-zoo3 opens it.

    Workers started together on one fresh database race to create its tables and the study; optuna's
    ``load_if_exists`` covers only the second race. Retrying makes simultaneous starts safe.
    Journal storages (``*.log``) are left to rl-zoo3.

    :param storage: Optuna storage URL (e.g. ``sqlite:///sweep.db``, ``postgresql://...``)
    :param study_name: Study name, shared by all workers
    :param n_tries: Attempts before giving up
    """
    import optuna

    if storage.endswith(".log"):
        return
    for attempt in range(n_tries):
        try:
            optuna.create_study(storage=storage, study_name=study_name, direction="maximize", load_if_exists=True)
            return
        except Exception:
            if attempt == n_tries - 1:
                raise
            time.sleep(0.2 + random.random())


class GoalSuccessZooCallback(BaseCallback):
    """
    :class:`~sb3_pixgoal.training.callbacks.GoalSuccessEvalCallback` for a zoo YAML ``callback:`` entry.

    A YAML entry can only pass constants, so the eval env is made from the training env's own spec (id and
    ``env_kwargs``, including ``-params env_kwargs:...`` overrides), lazily at the first evaluation (Optuna trials
    shorter than ``eval_freq`` build nothing). ``evaluations.jsonl`` and ``best_success_model.zip`` go to the run's
    log folder (the folder of its monitor file), if it has one.

    :param eval_freq: Evaluate every this many env steps per env of the run (``num_timesteps / n_envs``)
    :param eval_set: ``"dev"`` (default), ``"test"`` or the first seed of a custom set (see
        :func:`~sb3_pixgoal.training.eval_sets.make_eval_pairs`)
    :param protocol: ``"pairs"`` (``n_pairs`` pairs, each with its own goal), ``"paper"`` (``n_goals x n_starts``)
        or ``"benchmark"`` (the env's ``benchmark_goals``, each from ``n_starts`` starts)
    :param n_pairs: Pairs of the ``"pairs"`` protocol
    :param n_starts: Starts of the ``"paper"`` and ``"benchmark"`` protocols
    :param n_goals: Goals of the ``"paper"`` protocol
    :param n_parallel: Episodes run in lockstep
    :param deterministic: Deterministic actions
    :param verbose: 1 prints each evaluation
    """

    def __init__(
        self,
        eval_freq: int = 5000,
        eval_set: str | int = "dev",
        protocol: str = "pairs",
        n_pairs: int = 100,
        n_starts: int = 10,
        n_goals: int = 10,
        n_parallel: int = 10,
        deterministic: bool = True,
        verbose: int = 1,
    ) -> None:
        super().__init__(verbose)
        self.eval_kwargs: dict[str, Any] = dict(
            eval_set=eval_set,
            protocol=protocol,
            n_pairs=n_pairs,
            n_starts=n_starts,
            n_goals=n_goals,
            n_parallel=n_parallel,
            deterministic=deterministic,
        )
        self.eval_freq = eval_freq
        self.evaluator: GoalSuccessEvalCallback | None = None

    def _log_dir(self) -> str | None:
        """:return: The folder of the training env's monitor file (the zoo run folder), None if not logged"""
        assert self.training_env is not None
        if not self.training_env.has_attr("results_writer"):
            return None
        writer = self.training_env.get_attr("results_writer", indices=[0])[0]
        return None if writer is None else os.path.dirname(writer.file_handler.name)

    def _make_evaluator(self) -> GoalSuccessEvalCallback:
        assert self.training_env is not None
        spec = self.training_env.get_attr("spec", indices=[0])[0]
        log_dir = self._log_dir()
        evaluator = GoalSuccessEvalCallback(
            spec.id,
            env_kwargs=dict(spec.kwargs),
            eval_freq=0,  # driven by this callback
            best_model_save_path=None if log_dir is None else os.path.join(log_dir, "best_success_model"),
            log_path=log_dir,
            verbose=self.verbose,
            **self.eval_kwargs,
        )
        evaluator.init_callback(self.model)
        return evaluator

    def _on_step(self) -> bool:
        if evaluation_due(self, self.eval_freq):
            if self.evaluator is None:
                self.evaluator = self._make_evaluator()
            self.evaluator.num_timesteps = self.num_timesteps
            self.evaluator.evaluate()
        return True


def _params(values: list[str]) -> dict[str, Any]:
    """
    :param values: The ``-params`` arguments, ``KEY:VALUE`` each.
    :return: The values as rl-zoo3's ``StoreDict`` evaluates them (Python expressions, in its module's names).
    :raises ValueError: For an argument without ``:`` or a value that does not evaluate, naming it.
    """
    import rl_zoo3.utils

    params = {}
    for argument in values:
        key, colon, value = argument.partition(":")
        if not colon or not key:
            raise ValueError(f"-params {argument!r} is not KEY:VALUE: write e.g. -params batch_size:64.")
        try:
            params[key] = eval(value, vars(rl_zoo3.utils))  # as StoreDict does
        except Exception as error:
            raise ValueError(
                f"-params {argument!r}: {value!r} is not a Python expression ({type(error).__name__}: {error}); "
                "quote strings, e.g. -params reward_fn:\"'oracle'\"."
            ) from None
    return params


def check_train_arguments(argv: list[str]) -> None:
    """
    Check what ``train`` reads before rl-zoo3 reads it, so that a mistake is one line naming the file, key or flag
    (rl-zoo3 would fail later with a traceback): the env id, the config (a YAML mapping with an entry for the env),
    the entry's keys and values and the ``-params`` on top of them (:func:`~sb3_pixgoal.zoo.config.entry_values`).

    :param argv: The arguments handed to rl-zoo3 (:func:`with_defaults`).
    :raises ValueError: Naming the problem and the fix.
    :raises FileNotFoundError: If the config is missing.
    """
    import gymnasium as gym

    from sb3_pixgoal.envs import ENV_IDS

    parser = argparse.ArgumentParser(add_help=False)  # rl-zoo3's own flags, of the same names
    parser.add_argument("--algo", default=ALGO_NAME)
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("-conf", "--conf-file", default=None)
    parser.add_argument("-params", "--hyperparams", nargs="+", default=[])
    parser.add_argument("--gym-packages", nargs="+", default=[])
    args, _ = parser.parse_known_args(argv)
    if args.algo != ALGO_NAME:
        return
    for package in args.gym_packages:
        importlib.import_module(package)
    if args.env not in gym.registry:
        raise ValueError(f"Unknown --env {args.env!r}: give a registered env id, e.g. {', '.join(ENV_IDS)}.")
    params = _params(args.hyperparams)
    if args.conf_file is None or not args.conf_file.endswith((".yml", ".yaml")):
        return  # rl-zoo3 reads a Python config module itself
    entries = read_zoo_config(args.conf_file, flag="-conf", loader=yaml.UnsafeLoader)  # rl-zoo3's loader
    entry = entries.get(args.env, entries.get("default"))
    if entry is None:
        raise ValueError(
            f"{args.conf_file} has no entry for {args.env!r}; it has {sorted(entries)}: add one, or pass -conf PATH."
        )
    entry_values({**entry, **params}, f"{args.conf_file}: {args.env}", tuple(params))


def main(argv: list[str] | None = None) -> None:
    """
    Entry point: ``python -m sb3_pixgoal.zoo train|enjoy [rl-zoo3 flags]``.

    :param argv: Arguments after the program name (defaults to ``sys.argv[1:]``)
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] not in COMMANDS:
        print(f"usage: python -m sb3_pixgoal.zoo {{{','.join(COMMANDS)}}} [rl-zoo3 options]", file=sys.stderr)
        raise SystemExit(2)
    command = argv[0]
    try:
        zoo_argv = with_defaults(command, argv[1:])  # finds the shipped config
        if command == "train":
            check_train_arguments(zoo_argv)
    except (ValueError, OSError) as error:  # a mistake in what the user gave: one line, as sb3-pixgoal's CLI prints
        print(f"python -m sb3_pixgoal.zoo {command}: error: {' '.join(str(error).split())}", file=sys.stderr)
        raise SystemExit(2) from None
    register_zoo()
    reuse_freed_memory()
    storage, study_name = _option_value(zoo_argv, "--storage"), _option_value(zoo_argv, "--study-name")
    optimize = _has_option(zoo_argv, ("-optimize",), "--optimize-hyperparameters")
    if command == "train" and optimize and storage is not None and study_name is not None:
        ensure_study(storage, study_name)
    # rl-zoo3 parses sys.argv itself
    sys.argv = [f"{sys.argv[0]} {command}", *zoo_argv]
    if command == "train":
        from rl_zoo3.train import train

        train()
    else:
        from rl_zoo3.enjoy import enjoy

        enjoy()
