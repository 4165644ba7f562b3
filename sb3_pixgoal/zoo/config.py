"""The shipped rl-zoo-style config (``zoo_configs/contrastive_td3.yml``): where it is and what an entry holds.

Kept free of rl-zoo3 imports so ``sb3-pixgoal train`` and the benchmarks read the same tuned values as the zoo.
"""

import difflib
import importlib
import inspect
import os
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise, OrnsteinUhlenbeckActionNoise
from stable_baselines3.common.utils import LinearSchedule

from sb3_pixgoal.common.noise import LinearNormalActionNoise
from sb3_pixgoal.contrastive_td3.policies import FORMER_ARGUMENTS, policy_kwargs_entry

#: File name of the shipped zoo config.
CONFIG_NAME = "contrastive_td3.yml"
#: Folder of the zoo configs: at the top of the repository, and inside the installed package (setup.py copies it).
CONFIG_DIR = "zoo_configs"
#: Environment variable that points to another default config.
CONFIG_ENV_VAR = "SB3_PIXGOAL_ZOO_CONFIG"


def find_zoo_config() -> str:
    """
    Locate the zoo config: ``$SB3_PIXGOAL_ZOO_CONFIG`` if set, else ``zoo_configs/contrastive_td3.yml``: at the top of
    the clone when the package is imported from one, else the copy that the installed wheel carries
    (``sb3_pixgoal/zoo_configs/``).

    :return: Path of the config file
    :raises FileNotFoundError: With the places looked at, if none has it
    """
    package = Path(__file__).resolve().parents[1]
    in_clone = (package.parent / "setup.cfg").is_file()
    candidates = [(package.parent if in_clone else package) / CONFIG_DIR / CONFIG_NAME]
    if os.environ.get(CONFIG_ENV_VAR):
        candidates.insert(0, Path(os.environ[CONFIG_ENV_VAR]))
    for candidate in candidates:
        if candidate.is_file():
            return str(candidate)
    raise FileNotFoundError(
        f"Cannot find the zoo config {CONFIG_NAME}; looked at: {', '.join(map(str, candidates))}. "
        f"Pass one with -conf PATH, or set {CONFIG_ENV_VAR}."
    )


#: Entry keys that may hold a schedule string (``lin_<initial value>``).
SCHEDULE_KEYS = ("learning_rate",)
#: ``policy_kwargs`` keys that may hold one: the encoder's and the bilinear head's learning rates.
POLICY_SCHEDULE_KEYS = ("encoder_lr", "contrastive_lr")
#: Entry keys only rl-zoo3 understands; not ContrastiveTD3 arguments.
ZOO_ONLY_KEYS = (
    "n_timesteps",
    "policy",
    "env_wrapper",
    "vec_env_wrapper",
    "normalize",
    "monitor_kwargs",
    "callback",
    "frame_stack",
)
#: Entry keys rl-zoo3 reads beyond :data:`ZOO_ONLY_KEYS` and the algorithm's arguments.
ZOO_READ_KEYS = ("n_envs", "noise_type", "noise_std", "env_kwargs")
#: DrQ-v2's decaying std (its ``stddev_schedule``), which ``noise_std`` may hold: ``linear(initial,final,steps)``.
NOISE_SCHEDULE = re.compile(r"linear\(([^,]+),([^,]+),([^,]+)\)")
NOISE_EXAMPLE = "write e.g. noise_std: 0.1, or noise_std: 'linear(1.0,0.1,500000)' to decay it over 500000 env steps"
#: Zoo-only keys that change the env rl-zoo3 trains on and that the readers here do not apply: only off is accepted.
ZOO_ENV_KEYS = ("normalize", "frame_stack", "vec_env_wrapper")


def linear_schedule(initial_value: float) -> LinearSchedule:
    """
    The zoo's ``lin_<initial value>``: linear from ``initial_value`` at the start of ``learn`` to 0 at its end.

    :param initial_value: Value at progress remaining 1.
    :return: SB3's schedule, a function of the progress remaining (1 to 0)
    """
    return LinearSchedule(initial_value, 0.0, 1.0)


def parse_schedule(key: str, value: Any) -> Any:
    """
    Turn an entry's ``lin_<float>`` string into :func:`linear_schedule`, as rl-zoo3 does; other values pass through.

    A number left as a string is read as a float: PyYAML loads ``1e-3`` (no dot) as the string ``"1e-3"``.

    :param key: Entry key (for the error message).
    :param value: Entry value.
    :return: The schedule, the number, or ``value`` unchanged if it is not a string
    :raises ValueError: For a string that is neither a number nor ``lin_<float>``
    """
    if not isinstance(value, str):
        return value
    prefix, _, number = value.partition("_")
    try:
        return linear_schedule(float(number)) if prefix == "lin" else float(value)
    except ValueError:
        raise ValueError(f"{key}: {value!r} is not a number or a linear schedule; write e.g. 1e-3 or lin_1e-3.") from None


def parse_policy_schedules(policy_kwargs: dict[str, Any]) -> dict[str, Any]:
    """
    :param policy_kwargs: An entry's ``policy_kwargs``, evaluated.
    :return: A copy with the learning rates of :data:`POLICY_SCHEDULE_KEYS` read by :func:`parse_schedule`.
    """
    return {key: parse_schedule(key, value) if key in POLICY_SCHEDULE_KEYS else value for key, value in policy_kwargs.items()}


def merge_kwargs(base: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """
    :param base: Keyword arguments, e.g. a zoo entry's.
    :param overrides: Keyword arguments set on top of them.
    :return: ``base`` updated by ``overrides``, dictionaries merged key by key at every depth (so that an override of
        ``policy_kwargs["features_extractor_kwargs"]`` keeps the entry's other encoder options).
    """
    merged = dict(base)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            value = merge_kwargs(merged[key], value)
        merged[key] = value
    return merged


def read_zoo_config(path: str, flag: str = "--config", loader: type[yaml.SafeLoader] = yaml.SafeLoader) -> dict[str, Any]:
    """
    :param path: A zoo config (YAML).
    :param flag: The flag that named it, for the messages.
    :param loader: The YAML loader (rl-zoo3 reads its config with ``yaml.UnsafeLoader``).
    :return: Its entries, env id -> entry.
    :raises FileNotFoundError: If there is no such file.
    :raises ValueError: If it is not YAML, or not a mapping of env ids to mappings.
    """
    if not os.path.isfile(path):
        raise FileNotFoundError(f"No file {path}: give {flag} a zoo YAML, e.g. the shipped {find_zoo_config()}.")
    try:
        entries = yaml.load(Path(path).read_text(), Loader=loader)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        at = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = getattr(error, "problem", None) or " ".join(str(error).split())
        raise ValueError(f"{path} is not valid YAML ({at}{problem}): fix the file.") from None
    if not isinstance(entries, dict) or not all(isinstance(entry, dict) for entry in entries.values()):
        raise ValueError(
            f"{path} is not a zoo config: it must map each env id to its entry of hyperparameters, e.g. "
            "'PixelGoalReacher-v0: {batch_size: 128}'."
        )
    return entries


def _argument_defaults() -> dict[str, Any]:
    """:return: ContrastiveTD3's arguments that an entry may set, with their defaults."""
    from sb3_pixgoal.contrastive_td3 import ContrastiveTD3

    parameters = inspect.signature(ContrastiveTD3.__init__).parameters
    return {name: p.default for name, p in parameters.items() if name not in ("self", "policy", "env", "_init_setup_model")}


def _as_number(value: Any, whole: bool) -> int | float | None:
    """:return: ``value`` as a number (a whole one if ``whole``): PyYAML 1.1 reads ``2e2`` (no dot) as a string."""
    if isinstance(value, bool):
        return None
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            return None
    if not isinstance(value, int | float):
        return None
    if whole:
        return int(value) if float(value).is_integer() else None
    return value


def entry_values(entry: dict[str, Any], where: str, params: Sequence[str] = ()) -> dict[str, Any]:
    """
    Check an entry's keys and the types of its values, before any work, and read the numbers PyYAML left as strings
    (``2e2``, ``1e-3``: no dot) as numbers.

    :param entry: An entry as the YAML has it (with ``-params`` overrides on top, for rl-zoo3).
    :param where: The file and entry, for the messages (``"conf.yml: PixelGoalReacher-v0"``).
    :param params: The keys that ``-params`` gave, named as such in the messages.
    :return: A copy of the entry, its numbers read.
    :raises ValueError: For a key that is neither a ContrastiveTD3 argument nor a zoo key (naming the nearest one),
        a policy option at the top level, an unknown policy or a value of the wrong type.
    """
    from sb3_pixgoal.contrastive_td3 import ContrastiveTD3

    defaults = _argument_defaults()
    known = [*defaults, *ZOO_ONLY_KEYS, *ZOO_READ_KEYS]
    values = dict(entry)
    for key, value in entry.items():
        source = f"-params sets {key}" if key in params else f"{where} sets {key}"
        if key in FORMER_ARGUMENTS:
            fix = policy_kwargs_entry(FORMER_ARGUMENTS[key])
            raise ValueError(f'{source}, a policy option: write policy_kwargs: "dict({fix})".')
        if key not in known:
            near = difflib.get_close_matches(key, known, n=1)
            hint = f"did you mean {near[0]}?" if near else "remove it (docs/zoo.md lists the keys)."
            raise ValueError(f"{source}, which is neither a ContrastiveTD3 argument nor an rl-zoo3 key: {hint}")
        default = defaults.get(key)
        if key == "policy":
            if not isinstance(value, str) or (value not in ContrastiveTD3.policy_aliases and "." not in value):
                raise ValueError(f"{source}: {value!r}, not a policy: write one of {sorted(ContrastiveTD3.policy_aliases)}.")
        elif key == "n_timesteps" or (isinstance(default, int | float) and not isinstance(default, bool)):
            whole = key == "n_timesteps" or isinstance(default, int)
            if key == "train_freq" and isinstance(value, list | tuple):
                continue  # (frequency, unit), rl-zoo3's other form
            if key in SCHEDULE_KEYS and isinstance(value, str) and value.startswith("lin_"):
                continue
            number = _as_number(value, whole)
            if number is None or (whole and number < 0) or (key == "n_timesteps" and number < 1):
                kind = "a whole number" + (" >= 1" if key == "n_timesteps" else "") if whole else "a number"
                raise ValueError(f"{source}: {value!r}, which is not {kind}: write e.g. {key}: {default or 10000}.")
            values[key] = number
        elif isinstance(default, bool) and not isinstance(value, bool):
            raise ValueError(f"{source}: {value!r}, which is not true or false: write e.g. {key}: {default}.")
        elif isinstance(default, str) and not isinstance(value, str):
            raise ValueError(f"{source}: {value!r}, which is not a string: write e.g. {key}: {default!r}.")
    return values


def read_zoo_entry(env_id: str, path: str | None = None) -> dict[str, Any]:
    """
    :param env_id: Registered env id (the entry's key).
    :param path: Config file; None uses :func:`find_zoo_config`.
    :return: The raw entry of ``env_id``, every key as the YAML has it
    :raises ValueError: If the config has no entry for ``env_id``, or the entry an unknown key or a value of the wrong
        type (:func:`entry_values`)
    :raises ValueError: If it sets ``normalize``, ``frame_stack`` or ``vec_env_wrapper``, which only rl-zoo3 applies
    """
    path = path or find_zoo_config()
    entries = read_zoo_config(path)
    if env_id not in entries:
        raise ValueError(f"{path} has no entry for {env_id!r}; it has {sorted(entries)}: add one, or pass --config none.")
    entry = dict(entries[env_id])
    entry_values(entry, f"{path}: {env_id}")
    for key in ZOO_ENV_KEYS:
        if entry.get(key) not in (None, False):
            raise ValueError(
                f"{path}: {env_id} sets {key}: {entry[key]!r}, which only rl-zoo3 applies; `sb3-pixgoal train` and "
                f"benchmarks/reproduce.py would train without it. Run `python -m sb3_pixgoal.zoo train`, or remove "
                f"{key}."
            )
    return entry


def load_zoo_entry(env_id: str, path: str | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """
    Read the config entry of ``env_id`` as keyword arguments.

    :param env_id: Registered env id (the entry's key).
    :param path: Config file; None uses :func:`find_zoo_config`.
    :return: ``(algorithm_kwargs, env_kwargs)``: ContrastiveTD3 keyword arguments (the zoo's ``dict(...)``
        strings evaluated, ``lin_<value>`` learning rates as :func:`linear_schedule`, the buffer class left to
        ContrastiveTD3's default) and the env's constructor kwargs. The entry's ``env_wrapper`` is read by
        :func:`load_zoo_env_wrapper`; its ``noise_type`` / ``noise_std``, which need the env's action space, are
        left for :func:`apply_zoo_action_noise`.
    """
    return parse_zoo_entry(read_zoo_entry(env_id, path))


def parse_zoo_entry(raw: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """
    :param raw: An entry as :func:`read_zoo_entry` returns it.
    :return: ``(algorithm_kwargs, env_kwargs)``, see :func:`load_zoo_entry`.
    """
    entry = {key: value for key, value in entry_values(raw, "the zoo entry").items() if key not in ZOO_ONLY_KEYS}
    for key in ("replay_buffer_kwargs", "policy_kwargs"):
        if isinstance(entry.get(key), str):
            entry[key] = eval(entry[key], {"dict": dict})  # the zoo's convention: "dict(...)" strings
    for key in SCHEDULE_KEYS:
        if key in entry:
            entry[key] = parse_schedule(key, entry[key])
    if "policy_kwargs" in entry:
        entry["policy_kwargs"] = parse_policy_schedules(entry["policy_kwargs"])
    entry.pop("replay_buffer_class", None)  # EncoderHerReplayBuffer, ContrastiveTD3's default on goal envs
    return entry, dict(entry.pop("env_kwargs", None) or {})


def parse_env_wrapper(value: Any) -> Callable[[gym.Env], gym.Env] | None:
    """
    Read an entry's ``env_wrapper`` as rl-zoo3 does: ``module.Class``, ``{module.Class: {kwargs}}``, or a list of
    them, applied in order (the first innermost).

    :param value: The entry's ``env_wrapper`` (None: no wrapper).
    :return: A function that wraps an env, or None
    :raises ValueError: For a value of another shape, or a name that does not import
    """
    if value is None:
        return None
    wrappers = []
    for item in value if isinstance(value, list) else [value]:
        if isinstance(item, dict) and len(item) == 1:
            name, kwargs = next(iter(item.items()))
        elif isinstance(item, str):
            name, kwargs = item, {}
        else:
            raise ValueError(
                f"env_wrapper: {item!r} is neither 'module.Class' nor a one-key mapping {{'module.Class': {{kwargs}}}}; "
                "check the YAML's indentation."
            )
        module_name, _, class_name = name.rpartition(".")
        try:
            wrapper_class = getattr(importlib.import_module(module_name), class_name)
        except (ImportError, AttributeError, ValueError) as error:
            raise ValueError(f"env_wrapper: cannot import {name!r} ({error}); write the full module.Class path.") from None
        wrappers.append((wrapper_class, dict(kwargs or {})))

    def wrap(env: gym.Env) -> gym.Env:
        for wrapper_class, kwargs in wrappers:
            env = wrapper_class(env, **kwargs)
        return env

    return wrap


def load_zoo_env_wrapper(env_id: str, path: str | None = None) -> Callable[[gym.Env], gym.Env] | None:
    """
    :param env_id: Registered env id (the entry's key).
    :param path: Config file; None uses :func:`find_zoo_config`.
    :return: The entry's ``env_wrapper`` (:func:`parse_env_wrapper`) for the training env, or None
    """
    return parse_env_wrapper(read_zoo_entry(env_id, path).get("env_wrapper"))


def zoo_action_noise(noise_type: str, noise_std: float | str, n_actions: int) -> ActionNoise:
    """
    The action noise of rl-zoo3's ``noise_type`` / ``noise_std`` keys, built as its ``ExperimentManager`` does, and a
    decaying Gaussian std written as DrQ-v2 writes its ``stddev_schedule``: ``linear(initial,final,steps)``.

    :param noise_type: ``normal`` (Gaussian) or ``ornstein-uhlenbeck``.
    :param noise_std: Standard deviation of the noise on every action dimension, or ``"linear(1.0,0.1,500000)"``
        (with ``normal``): from 1.0 at the first env step to 0.1 at step 500000 (counted per env), then 0.1
        (:class:`~sb3_pixgoal.common.noise.LinearNormalActionNoise`).
    :param n_actions: Action dimension.
    :return: The noise object for the algorithm's ``action_noise``
    :raises ValueError: For another noise type, or a ``noise_std`` that is neither a number >= 0 nor such a schedule
    """
    mean, ones = np.zeros(n_actions), np.ones(n_actions)
    schedule = NOISE_SCHEDULE.fullmatch(noise_std.replace(" ", "")) if isinstance(noise_std, str) else None
    if schedule is not None:
        text_initial, text_final, text_steps = schedule.groups()
        initial, final = _as_number(text_initial, whole=False), _as_number(text_final, whole=False)
        steps = _as_number(text_steps, whole=True)
        if None in (initial, final, steps) or min(initial, final) < 0 or steps < 1:
            raise ValueError(f"noise_std: {noise_std!r} needs stds >= 0 and a whole number of steps >= 1: {NOISE_EXAMPLE}.")
        if noise_type != "normal":
            raise ValueError(f"noise_std: {noise_std!r} decays a Gaussian noise; write noise_type: 'normal'.")
        return LinearNormalActionNoise(mean=mean, sigma=initial * ones, final_sigma=final * ones, decay_steps=steps)
    std = _as_number(noise_std, whole=False)
    if std is None or std < 0:
        raise ValueError(f"noise_std: {noise_std!r} is neither a std >= 0 nor a schedule: {NOISE_EXAMPLE}.")
    if "normal" in noise_type:
        return NormalActionNoise(mean=mean, sigma=std * ones)
    if "ornstein-uhlenbeck" in noise_type:
        return OrnsteinUhlenbeckActionNoise(mean=mean, sigma=std * ones)
    raise ValueError(f"noise_type: {noise_type!r} is not a noise rl-zoo3 knows; write 'normal' or 'ornstein-uhlenbeck'.")


def apply_zoo_action_noise(hyperparams: dict[str, Any], action_space: gym.Space) -> dict[str, Any]:
    """
    Replace an entry's ``noise_type`` / ``noise_std`` by the ``action_noise`` object they mean, as rl-zoo3 does once
    it knows the env's action space (without them ContrastiveTD3 explores with a Gaussian noise of std 0.1).

    :param hyperparams: Algorithm keyword arguments from :func:`load_zoo_entry`.
    :param action_space: The training env's action space.
    :return: A copy of ``hyperparams`` with ``action_noise`` in place of the two keys
    :raises ValueError: If only one of the two keys is set, or the action space is not a ``Box``
    """
    hyperparams = dict(hyperparams)
    noise_type, noise_std = hyperparams.pop("noise_type", None), hyperparams.pop("noise_std", None)
    if noise_type is None and noise_std is None:
        return hyperparams
    if noise_type is None or noise_std is None:
        given, missing = ("noise_std", "noise_type") if noise_type is None else ("noise_type", "noise_std")
        raise ValueError(
            f"The entry sets {given} alone; rl-zoo3 builds the action noise from both: add {missing} "
            f"(e.g. noise_type: 'normal' with noise_std: 0.1), or remove {given}."
        )
    if not isinstance(action_space, gym.spaces.Box):
        raise ValueError(f"noise_type needs a Box action space, not {action_space}; remove noise_type and noise_std.")
    hyperparams["action_noise"] = zoo_action_noise(noise_type.strip(), noise_std, action_space.shape[0])
    return hyperparams
