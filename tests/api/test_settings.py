"""Service settings precedence: flags > ORDERTRACK_* environment > defaults."""

import pytest

from engine.errors import InputError
from service.settings import Settings, load_settings


def test_defaults():
    s = load_settings(env={})
    assert s == Settings()
    assert s.max_upload_bytes == 2 * 1024**3
    assert s.api_key is None


def test_env_then_flags():
    env = {"ORDERTRACK_PORT": "9001", "ORDERTRACK_DATA_DIR": "/tmp/x", "ORDERTRACK_WORKERS": "3",
           "ORDERTRACK_MAX_UPLOAD_MB": "5", "ORDERTRACK_API_KEY": "k", "ORDERTRACK_HOST": "0.0.0.0"}
    s = load_settings(env=env)
    assert (s.port, s.data_dir, s.workers, s.max_upload_mb, s.api_key, s.host) == (9001, "/tmp/x", 3, 5.0, "k",
                                                                                   "0.0.0.0")
    s = load_settings(env=env, port=8100, data_dir=None, workers=1)
    assert (s.port, s.data_dir, s.workers) == (8100, "/tmp/x", 1)


@pytest.mark.parametrize("env", [{"ORDERTRACK_PORT": "eighty"}, {"ORDERTRACK_WORKERS": "0"},
                                 {"ORDERTRACK_MAX_UPLOAD_MB": "-1"}])
def test_bad_values(env):
    with pytest.raises(InputError):
        load_settings(env=env)


def test_limits_env_then_flags():
    env = {"ORDERTRACK_MAX_QUEUED": "7", "ORDERTRACK_UPLOAD_IDLE_TIMEOUT_S": "2.5", "ORDERTRACK_WORKER_NICE": "5"}
    s = load_settings(env=env)
    assert (s.max_queued, s.upload_idle_timeout_s, s.worker_nice) == (7, 2.5, 5)
    s = load_settings(env=env, max_queued=3, upload_idle_timeout_s=None, worker_nice=0)
    assert (s.max_queued, s.upload_idle_timeout_s, s.worker_nice) == (3, 2.5, 0)


@pytest.mark.parametrize("env", [{"ORDERTRACK_MAX_QUEUED": "0"}, {"ORDERTRACK_UPLOAD_IDLE_TIMEOUT_S": "0"},
                                 {"ORDERTRACK_WORKER_NICE": "20"}, {"ORDERTRACK_WORKER_NICE": "-1"}])
def test_bad_limits(env):
    with pytest.raises(InputError):
        load_settings(env=env)


def test_serve_flags_reach_the_settings():
    import argparse

    from service.cli import serve as cli_serve

    parser = argparse.ArgumentParser()
    cli_serve.add_parser(parser.add_subparsers())
    args = parser.parse_args(["serve", "--max-queued", "4", "--upload-idle-timeout-s", "9", "--worker-nice", "3"])
    assert (args.max_queued, args.upload_idle_timeout_s, args.worker_nice) == (4, 9.0, 3)
    # no total request timeout (long uploads), only idle keep-alive and shutdown bounds
    assert set(cli_serve.UVICORN_TIMEOUTS) == {"timeout_keep_alive", "timeout_graceful_shutdown"}


def test_disk_reserve_and_analysis_budget():
    s = load_settings(env={})
    assert (s.min_free_mb, s.max_analysis_mb) == (100.0, 1024.0) and s.max_analysis_bytes == 1024 * 2**20
    env = {"ORDERTRACK_MIN_FREE_MB": "0", "ORDERTRACK_MAX_ANALYSIS_MB": "256"}
    s = load_settings(env=env)
    assert (s.min_free_bytes, s.max_analysis_bytes) == (0, 256 * 2**20)
    assert load_settings(env=env, max_analysis_mb=64).max_analysis_mb == 64


@pytest.mark.parametrize("env", [{"ORDERTRACK_MIN_FREE_MB": "-1"}, {"ORDERTRACK_MAX_ANALYSIS_MB": "0"},
                                 {"ORDERTRACK_MAX_ANALYSIS_MB": "nan"}, {"ORDERTRACK_MAX_ANALYSIS_MB": "lots"}])
def test_bad_reserve_and_budget(env):
    with pytest.raises(InputError):
        load_settings(env=env)


def test_serve_max_analysis_flag():
    import argparse

    from service.cli import serve as cli_serve

    parser = argparse.ArgumentParser()
    cli_serve.add_parser(parser.add_subparsers())
    assert parser.parse_args(["serve", "--max-analysis-mb", "300"]).max_analysis_mb == 300.0
