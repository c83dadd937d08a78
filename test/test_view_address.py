"""exo_view's address rule: loopback by default, anything else only when allowed, with one
warning line."""

import pytest

from exo_ros.schema import ConfigError
from exo_ros.view.address import check_address, is_loopback


@pytest.mark.parametrize("host", ["127.0.0.1", "127.0.1.1", "localhost", "::1", "[::1]",
                                  "LOCALHOST"])
def test_loopback_needs_nothing(host):
    assert is_loopback(host)
    assert check_address(host, allow_remote=False) is None


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "192.0.2.7", "exo-host.local", "10.1.2.3"])
def test_other_hosts_need_allow_remote(host):
    assert not is_loopback(host)
    with pytest.raises(ConfigError, match="allow_remote:=true"):
        check_address(host, allow_remote=False)
    warning = check_address(host, allow_remote=True, port=9000)
    assert warning is not None and "\n" not in warning
    assert f"ws://{host}:9000" in warning and "beyond this machine" in warning


def test_empty_host_is_refused():
    with pytest.raises(ConfigError, match="empty"):
        check_address(" ", allow_remote=True)
