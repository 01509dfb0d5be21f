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
