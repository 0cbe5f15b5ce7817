"""``rsv robot-sim`` and ``rsv hardware-contact``: bad input is one line and exit status 2."""

import pytest

from rsv_drake.cli import main


def test_bad_arguments_exit_2(capsys, tmp_path):
    assert main(["robot-sim", "--image-rate", "-1", "--lcm-url", "memq://cli"]) == 2
    assert "--image-rate" in capsys.readouterr().err
    assert main(["hardware-contact", "--lcm-url", "udpm://239.241.129.92:20185?ttl=1"]) == 2
    assert "ttl=0" in capsys.readouterr().err
    (tmp_path / "rec").mkdir()
    (tmp_path / "rec" / "frames.rec").write_bytes(b"")
    args = ["hardware-contact", "--lcm-url", "memq://cli", "--image-lcm-url", "memq://cli"]
    assert main([*args, "--record", str(tmp_path / "rec")]) == 2
    assert "not empty" in capsys.readouterr().err
    assert main(["robot-sim", "--scenario", str(tmp_path / "none.yaml")]) == 2


def test_no_robot_on_the_bus_is_a_clear_error(capsys):
    args = ["hardware-contact", "--lcm-url", "memq://nobody", "--image-lcm-url", "memq://nobody"]
    assert main([*args, "--status-timeout", "0.2"]) == 2
    err = capsys.readouterr().err
    assert "no IIWA_STATUS on memq://nobody within 0.2 s" in err and "robot-sim" in err


@pytest.mark.parametrize("command", ["robot-sim", "hardware-contact"])
def test_help_lists_the_lcm_urls(command, capsys):
    with pytest.raises(SystemExit):
        main([command, "--help"])
    assert "--lcm-url" in capsys.readouterr().out
