"""rl-zoo3 integration: the launcher, the Optuna sampler, and two-worker sweeps on a SQLite file and on PostgreSQL."""

import json
import os
import pwd
import shutil
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import gymnasium as gym
import optuna
import pytest
import yaml
from optuna.trial import TrialState
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.save_util import load_from_zip_file

import sb3_pixgoal
from sb3_pixgoal import ContrastiveTD3, EncoderHerReplayBuffer
from sb3_pixgoal.common.noise import LinearNormalActionNoise
from sb3_pixgoal.zoo.launcher import (
    ALGO_NAME,
    GYM_PACKAGE,
    GoalSuccessZooCallback,
    find_zoo_config,
    register_zoo,
    with_defaults,
)
from sb3_pixgoal.zoo.sampler import convert_contrastive_td3_params, sample_contrastive_td3_params

ENV_ID = "PixelGoalReacher-v0"
REPO_ROOT = Path(sb3_pixgoal.__file__).resolve().parent.parent
TINY_POLICY = "dict(net_arch=[32, 32], features_extractor_kwargs=dict(features_dim=16, n_filters=(8, 8), strides=(2, 2)))"
# Size-only overrides of the shipped YAML
TINY_PARAMS = [
    "env_kwargs:dict(image_size=36, episode_length=5)",
    "buffer_size:1000",
    "learning_starts:50",
    f"policy_kwargs:{TINY_POLICY}",
]


def run_zoo(*args: str, cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    """Run ``python -m sb3_pixgoal.zoo ARGS`` as a user would, from an unrelated folder."""
    env = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1", PYTHONPATH=str(REPO_ROOT))
    return subprocess.run(
        [sys.executable, "-m", "sb3_pixgoal.zoo", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )


def test_defaults_injected_once() -> None:
    config = find_zoo_config()
    assert Path(config) == REPO_ROOT / "zoo_configs" / "contrastive_td3.yml"
    argv = with_defaults("train", ["--env", ENV_ID])
    assert argv[:6] == ["--algo", ALGO_NAME, "--gym-packages", GYM_PACKAGE, "-conf", config]
    assert argv[6:] == ["--env", ENV_ID]
    # Given by the user (also as argparse prefixes / --opt=value): left alone
    user = ["--algo=td3", "--gym-pack", "my.envs", "--conf-file", "mine.yml", "--env", ENV_ID]
    assert with_defaults("train", user) == user
    # enjoy has no -conf; its default folder would try the Hugging Face hub
    assert with_defaults("enjoy", ["--env", ENV_ID]) == [
        "--algo",
        ALGO_NAME,
        "--gym-packages",
        GYM_PACKAGE,
        "-f",
        "logs",
        "--env",
        ENV_ID,
    ]
    assert with_defaults("enjoy", ["-f", "runs"])[-2:] == ["-f", "runs"]


def test_find_zoo_config_error(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setattr("sb3_pixgoal.zoo.config.CONFIG_NAME", "missing.yml")
    with pytest.raises(FileNotFoundError, match="-conf PATH"):
        find_zoo_config()
    custom = tmp_path / "missing.yml"
    custom.write_text("{}")
    monkeypatch.setenv("SB3_PIXGOAL_ZOO_CONFIG", str(custom))
    assert find_zoo_config() == str(custom)


def test_register_zoo() -> None:
    import rl_zoo3
    import rl_zoo3.train
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER

    register_zoo()
    assert rl_zoo3.ALGOS[ALGO_NAME] is ContrastiveTD3
    assert HYPERPARAMS_SAMPLER[ALGO_NAME] is sample_contrastive_td3_params
    assert HYPERPARAMS_CONVERTER[ALGO_NAME] is convert_contrastive_td3_params
    assert rl_zoo3.train.ExperimentManager.__name__ == "PixGoalExperimentManager"


@pytest.mark.parametrize("using_her_replay_buffer", [False, True])
def test_sampler_builds_model(using_her_replay_buffer: bool, tiny_policy_kwargs: dict) -> None:
    study = optuna.create_study(direction="maximize", sampler=optuna.samplers.RandomSampler(seed=0))
    trial = study.ask()
    her_kwargs = dict(goal_selection_strategy="future", n_sampled_goal=4, reward_fn="oracle")
    hyperparams = sample_contrastive_td3_params(
        trial, 2, 1, dict(using_her_replay_buffer=using_her_replay_buffer, her_kwargs=her_kwargs), tiny_policy_kwargs
    )
    # The sampled policy options go on top of the configured (tiny) policy, which survives the trial
    policy_kwargs = hyperparams["policy_kwargs"]
    assert policy_kwargs["net_arch"] == tiny_policy_kwargs["net_arch"]
    assert policy_kwargs["features_extractor_kwargs"] == {
        **tiny_policy_kwargs["features_extractor_kwargs"],
        "augmentation_pad": trial.params["augmentation_pad"],
    }
    buffer_kwargs = hyperparams["replay_buffer_kwargs"]
    assert buffer_kwargs["n_sampled_goal"] == trial.params["n_sampled_goal"]
    # With SB3's plain HerReplayBuffer there is no latent reward to tune: the configured one stays
    assert buffer_kwargs["reward_fn"] == ("oracle" if using_her_replay_buffer else trial.params["reward_fn"])
    assert trial.user_attrs["worker"].endswith(f":{os.getpid()}")

    env = gym.make(ENV_ID, image_size=36, episode_length=5)
    model = ContrastiveTD3(
        "MultiInputPolicy",
        env,
        buffer_size=100,
        replay_buffer_class=EncoderHerReplayBuffer,
        **hyperparams,
    )
    assert model.batch_size == trial.params["batch_size"]
    assert model.encoder_tau == trial.params["encoder_tau"]
    assert model.policy.encoder.augmentation_pad == trial.params["augmentation_pad"]
    assert model.contrastive_lr_schedule(1) == pytest.approx(trial.params["contrastive_learning_rate"])
    assert model.replay_buffer.n_sampled_goal == trial.params["n_sampled_goal"]
    # The converter (used by --trial-id) gives the same hyperparameters, noise as rl-zoo3's noise_type/noise_std
    converted = convert_contrastive_td3_params(trial.params, her_kwargs, tiny_policy_kwargs)
    assert converted.pop("noise_type") == "normal"
    assert converted.pop("noise_std") == pytest.approx(float(hyperparams.pop("action_noise")._sigma[0]))
    assert converted == hyperparams


def test_goal_success_zoo_callback(tmp_path: Path, tiny_policy_kwargs: dict) -> None:
    # The eval env comes from the training env's spec (36 px here, not the 64 px default) and logs to its monitor folder
    env = make_vec_env(ENV_ID, env_kwargs=dict(image_size=36, episode_length=5), monitor_dir=str(tmp_path))
    model = ContrastiveTD3(
        "MultiInputPolicy", env, buffer_size=100, learning_starts=10, batch_size=8, policy_kwargs=tiny_policy_kwargs
    )
    callback = GoalSuccessZooCallback(eval_freq=10, n_pairs=2, verbose=0)
    model.learn(20, callback=callback)
    lines = (tmp_path / "evaluations.jsonl").read_text().splitlines()
    assert [json.loads(line)["timesteps"] for line in lines] == [10, 20]
    assert all(json.loads(line)["n_episodes"] == 2 for line in lines)
    assert (tmp_path / "best_success_model" / "best_model.zip").is_file()


def test_pose_entries_are_scored_on_the_benchmark_goals(tmp_path: Path, tiny_policy_kwargs: dict) -> None:
    entries = yaml.safe_load((REPO_ROOT / "zoo_configs" / "contrastive_td3.yml").read_text())
    kwargs = [entries[env_id]["callback"][0]["sb3_pixgoal.zoo.GoalSuccessZooCallback"]
              for env_id in ("PixelGoalWalkerPose-v0", "PixelGoalQuadrupedPose-v0")]  # fmt: skip
    assert kwargs[0] == kwargs[1] and kwargs[0]["protocol"] == "benchmark"
    env = make_vec_env("PixelGoalWalkerPose-v0", env_kwargs=dict(image_size=36, episode_length=2), monitor_dir=str(tmp_path))
    model = ContrastiveTD3(
        "MultiInputPolicy", env, buffer_size=100, learning_starts=4, batch_size=4, policy_kwargs=tiny_policy_kwargs
    )
    model.learn(4, callback=GoalSuccessZooCallback(**dict(kwargs[0], eval_freq=4, n_starts=1), verbose=0))
    (evaluation,) = [json.loads(line) for line in (tmp_path / "evaluations.jsonl").read_text().splitlines()]
    assert evaluation["protocol"] == "benchmark" and evaluation["n_episodes"] == 12
    assert len(evaluation["success_by_goal"]) == 12


def test_the_launcher_overrides_a_pose_entrys_data_rate_and_noise(tmp_path: Path) -> None:
    env_id = "PixelGoalWalkerPose-v0"
    params = ["train_freq:2", "gradient_steps:1", "batch_size:8", *TINY_PARAMS[:2], "learning_starts:10", TINY_PARAMS[3]]
    params += ["noise_type:'normal'", "noise_std:'linear(0.5,0.1,40)'"]
    result = run_zoo(
        "train", "--env", env_id, "-n", "20", "-f", str(tmp_path / "logs"), "--seed", "0", "--num-threads", "1",
        "-params", *params, cwd=tmp_path,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    run_dir = tmp_path / "logs" / ALGO_NAME / f"{env_id}_1"
    data, _, _ = load_from_zip_file(run_dir / f"{env_id}.zip")
    assert data["train_freq"].frequency == 2 and data["gradient_steps"] == 1 and data["_n_updates"] == 5
    # One decay step per env step, the warm-up's random actions included (SB3 adds the noise to them too).
    noise = data["action_noise"]
    assert isinstance(noise, LinearNormalActionNoise) and noise.n_calls == 20 and noise.sigma == pytest.approx([0.3] * 6)
    config = yaml.unsafe_load((run_dir / env_id / "config.yml").read_text())
    assert dict(config)["train_freq"] == 2 and dict(config)["gradient_steps"] == 1


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Train a few hundred steps through the launcher from the shipped YAML; return the log folder."""
    folder = tmp_path_factory.mktemp("zoo")
    result = run_zoo(
        "train", "--env", ENV_ID, "-n", "300", "-f", str(folder / "logs"), "--seed", "0", "--num-threads", "1",
        "--save-freq", "150", "-params", *TINY_PARAMS, cwd=folder,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return folder / "logs"


def test_train_from_shipped_yaml(trained_run: Path) -> None:
    run_dir = trained_run / ALGO_NAME / f"{ENV_ID}_1"
    assert (run_dir / f"{ENV_ID}.zip").is_file()
    assert (run_dir / "run.lock").is_file()  # the run held its folder (sb3_pixgoal.training.run.Run)
    config = (run_dir / ENV_ID / "config.yml").read_text()
    assert "EncoderHerReplayBuffer" in config and "GoalSuccessZooCallback" in config and "is_success" in config
    monitor = (run_dir / "0.monitor.csv").read_text().splitlines()
    assert monitor[1] == "r,l,t,is_success"  # monitor_kwargs from the YAML
    assert len(monitor) - 2 == 300 // 5  # every 5-step episode of the 36 px env
    data, _, _ = load_from_zip_file(run_dir / f"{ENV_ID}.zip")
    assert data["observation_space"]["observation"].shape == (3, 36, 36)
    assert data["num_timesteps"] == 300 and data["learning_starts"] == 50 and data["batch_size"] == 128


def test_checkpoints_resume_with_their_replay_buffer(trained_run: Path) -> None:
    # --save-freq writes the package's checkpoints (model and replay buffer); --trained-agent restores both
    checkpoints = trained_run / ALGO_NAME / f"{ENV_ID}_1" / "checkpoints"
    assert {"rl_model_300_steps.zip", "rl_model_replay_buffer_300_steps.pkl", "rl_model_300_steps.json"} <= {
        path.name for path in checkpoints.iterdir()
    }
    resumed = trained_run.parent / "resumed"
    result = run_zoo(
        "train", "--env", ENV_ID, "-n", "20", "-f", str(resumed), "--seed", "1", "--num-threads", "1",
        "--trained-agent", str(checkpoints / "rl_model_300_steps.zip"), "-params", *TINY_PARAMS, cwd=trained_run.parent,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert "Loading the replay buffer of the checkpoint (rl_model_replay_buffer_300_steps.pkl)" in result.stdout
    assert (resumed / ALGO_NAME / f"{ENV_ID}_1" / f"{ENV_ID}.zip").is_file()


def test_enjoy(trained_run: Path) -> None:
    # No -f: enjoy must find "logs" in the working folder, and the 36 px env kwargs from the run's saved args
    result = run_zoo("enjoy", "--env", ENV_ID, "--no-render", "-n", "12", "--num-threads", "1", cwd=trained_run.parent)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert f"Loading {os.path.join('logs', ALGO_NAME, f'{ENV_ID}_1', f'{ENV_ID}.zip')}" in result.stdout
    assert result.stdout.count("Episode Length 5") == 2
    assert "Success rate:" in result.stdout


def run_two_workers(storage: str, study_name: str, folder: Path) -> set[str]:
    """
    Start two launcher workers together on one study, as on two machines of a sweep, and wait for both.

    :return: The workers' pids, as their trials record them (``worker`` is ``host:pid``).
    """
    env = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1", PYTHONPATH=str(REPO_ROOT))
    workers = []
    for seed in (1, 2):
        args = [
            "train", "--env", ENV_ID, "-optimize", "--storage", storage, "--study-name", study_name,
            "--n-trials", "2", "--n-jobs", "1", "--sampler", "random", "--pruner", "none",
            "-n", "60", "--eval-episodes", "1", "--n-evaluations", "1", "--no-optim-plots",
            "-f", str(folder / f"logs_{seed}"), "--seed", str(seed), "--num-threads", "1",
            "-params", "env_kwargs:dict(image_size=36, episode_length=5)", "buffer_size:500", "learning_starts:20",
            "batch_size:8", f"policy_kwargs:{TINY_POLICY}",
        ]  # fmt: skip
        workers.append(
            subprocess.Popen(
                [sys.executable, "-m", "sb3_pixgoal.zoo", *args],
                cwd=folder,
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
        )
    outputs = [worker.communicate(timeout=600)[0] for worker in workers]  # a guard against a hang
    for worker, output in zip(workers, outputs, strict=True):
        assert worker.returncode == 0, output[-4000:]
    return {str(worker.pid) for worker in workers}


def check_shared_study(storage: str, study_name: str, pids: set[str]) -> None:
    """Both workers' trials are in the study, complete, scored, distinct, and two from each worker."""
    study = optuna.load_study(study_name=study_name, storage=storage)
    trials = study.get_trials(deepcopy=False)
    assert len(trials) == 4
    assert sorted(trial.number for trial in trials) == [0, 1, 2, 3]
    assert all(trial.state == TrialState.COMPLETE for trial in trials), [trial.state for trial in trials]
    # rl-zoo3's own evaluation scored each trial: 1 episode of 5 steps, reward in [-5, 0]
    assert all(-5.0 <= trial.value <= 0.0 for trial in trials)
    assert {trial.user_attrs["worker"].rsplit(":", 1)[1] for trial in trials} == pids
    assert all(sum(t.user_attrs["worker"].endswith(f":{pid}") for t in trials) == 2 for pid in pids)
    assert {"learning_rate", "encoder_tau", "reward_fn", "n_sampled_goal", "pre_tanh_coef"} <= set(trials[0].params)
    # The random sampler drew each trial's own hyperparameters: no two trials share them
    assert len({tuple(sorted(trial.params.items())) for trial in trials}) == 4


def test_optuna_two_workers_share_sqlite(tmp_path: Path) -> None:
    # Two workers started together on one fresh database, as on two machines of a sweep
    storage, study_name = f"sqlite:///{tmp_path / 'sweep.db'}", "pixgoal-sweep"
    pids = run_two_workers(storage, study_name, tmp_path)
    check_shared_study(storage, study_name, pids)


def postgresql_bin() -> Path | None:
    """:return: The folder of PostgreSQL's server programs (Debian keeps them off ``PATH``), or None."""
    pg_ctl = shutil.which("pg_ctl")
    if pg_ctl is not None and shutil.which("initdb") is not None:
        return Path(pg_ctl).parent
    folders = sorted(Path("/usr/lib/postgresql").glob("*/bin"), key=lambda path: int(path.parent.name))
    found = [folder for folder in folders if (folder / "initdb").is_file() and (folder / "pg_ctl").is_file()]
    return found[-1] if found else None


def server_user() -> tuple[int, int] | None:
    """:return: The ``(uid, gid)`` to run the server as: postgres refuses root, so a non-root user there."""
    if os.geteuid() != 0:
        return None
    for name in ("postgres", "sb3pg"):
        try:
            entry = pwd.getpwnam(name)
            return entry.pw_uid, entry.pw_gid
        except KeyError:
            pass
    created = subprocess.run(["useradd", "--system", "--no-create-home", "sb3pg"], capture_output=True, text=True)
    if created.returncode != 0:
        pytest.skip(f"PostgreSQL refuses to run as root, and no user could be made for it: {created.stderr.strip()}")
    entry = pwd.getpwnam("sb3pg")
    return entry.pw_uid, entry.pw_gid


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture
def postgresql_url() -> Iterator[str]:
    """
    A throwaway PostgreSQL server on 127.0.0.1 (TCP only, a free port, trust authentication, its data in a fresh
    temporary folder), with one empty database; stopped and removed at the end. Skips where none can be started.

    :return: The database's SQLAlchemy URL, a sweep's ``--storage``.
    """
    pytest.importorskip("psycopg2", reason="psycopg2 (the tests extra) talks to PostgreSQL")
    bin_dir = postgresql_bin()
    if bin_dir is None:
        pytest.skip("no PostgreSQL server here: initdb and pg_ctl are neither on PATH nor in /usr/lib/postgresql")
    user = server_user()
    run_as = {} if user is None else dict(user=user[0], group=user[1], extra_groups=[])
    data_dir = Path(tempfile.mkdtemp(prefix="sb3pg-"))  # not under pytest's tmp_path: only root may enter that
    if user is not None:
        os.chown(data_dir, *user)
    port = free_port()
    pg_ctl = [str(bin_dir / "pg_ctl"), "-D", str(data_dir / "data"), "-w", "-t", "60"]
    try:
        initdb = subprocess.run(
            [str(bin_dir / "initdb"), "-D", str(data_dir / "data"), "-U", "sb3pg", "-A", "trust", "-E", "UTF8"],
            capture_output=True, text=True, cwd=data_dir, **run_as,
        )  # fmt: skip
        if initdb.returncode != 0:
            pytest.skip(f"initdb failed: {initdb.stderr.strip()[-500:]}")
        options = f"-c listen_addresses=127.0.0.1 -p {port} -c unix_socket_directories=''"
        started = subprocess.run(
            [*pg_ctl, "-o", options, "-l", str(data_dir / "server.log"), "start"],
            capture_output=True, text=True, cwd=data_dir, **run_as,
        )  # fmt: skip
        if started.returncode != 0:
            log = (data_dir / "server.log").read_text() if (data_dir / "server.log").exists() else started.stderr
            pytest.skip(f"the PostgreSQL server did not start: {log.strip()[-500:]}")
        try:
            import psycopg2

            connection = psycopg2.connect(host="127.0.0.1", port=port, user="sb3pg", dbname="postgres")
            connection.autocommit = True
            with connection.cursor() as cursor:
                cursor.execute("CREATE DATABASE optuna")
            connection.close()
            # The driver named: SQLAlchemy 2.1 reads a bare postgresql:// as psycopg 3, the tests extra has psycopg2
            yield f"postgresql+psycopg2://sb3pg@127.0.0.1:{port}/optuna"
        finally:
            subprocess.run([*pg_ctl, "-m", "fast", "stop"], capture_output=True, cwd=data_dir, **run_as)
    finally:
        shutil.rmtree(data_dir, ignore_errors=True)


def test_optuna_two_workers_share_postgresql(postgresql_url: str, tmp_path: Path) -> None:
    # Optuna's storage for workers on several machines: an RDB server, here PostgreSQL on 127.0.0.1
    pids = run_two_workers(postgresql_url, "pixgoal-sweep", tmp_path)
    check_shared_study(postgresql_url, "pixgoal-sweep", pids)
