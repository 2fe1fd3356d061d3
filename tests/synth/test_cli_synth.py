"""`covio synth` end to end: list, render to the KITTI layout, read back, bad arguments."""

from __future__ import annotations

import argparse

import numpy as np

from covio.cli import synth as synth_cli
from covio.data import KittiSequence
from covio.synth import SyntheticSequence


def run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    synth_cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["synth", *argv])
    return args.func(args)


def test_list_names_every_domain(capsys) -> None:
    assert run(["--list"]) == 0
    out = capsys.readouterr().out
    for name in ("sunny_city", "night_city", "forest_road", "snowy_road", "desert_road"):
        assert name in out


def test_render_and_read_back(tmp_path, capsys) -> None:
    argv = ["--domain", "snowy_road", "--frames", "6", "--height", "32", "--width", "96"]
    argv += ["--seed", "2", "--out", str(tmp_path), "--sequence-id", "07", "--no-progress"]
    assert run(argv) == 0
    assert "wrote 6 frames" in capsys.readouterr().out
    back = KittiSequence(tmp_path, "07")
    direct = SyntheticSequence("snowy_road", 6, 32, 96, seed=2)
    assert back.domain == "snowy_road" and len(back) == 6
    np.testing.assert_array_equal(back[5].image, direct[5].image)
    np.testing.assert_allclose(back[5].pose, direct[5].pose, atol=1e-8)
    header = (tmp_path / "sequences" / "07" / "imu.csv").read_text().splitlines()[0]
    assert header.startswith("timestamp_s,speed_mps,gyro_x_radps")


def test_unknown_domain_and_missing_out(tmp_path, capsys) -> None:
    from covio.cli import main

    assert main(["synth", "--domain", "moon", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("covio synth: error: unknown domain 'moon'; built-in: ")
    assert "Traceback" not in err and err.count("\n") == 1
    assert main(["synth", "--domain", "sunny_city"]) == 2
    assert "covio synth: error: --out is required" in capsys.readouterr().err


def test_list_names_every_drive_and_a_drive_renders_and_reads_back(tmp_path, capsys) -> None:
    from covio.synth import list_drives

    assert run(["--list"]) == 0
    out = capsys.readouterr().out
    assert "drives (--drive, synth:DOMAIN:drive=NAME):" in out
    for name in list_drives():
        assert f"  {name} " in out
    argv = ["--domain", "night_city", "--drive", "highway", "--frames", "5", "--height", "16"]
    argv += ["--width", "48", "--out", str(tmp_path), "--no-progress"]
    assert run(argv) == 0
    assert "wrote 5 frames of night_city-highway-seed0" in capsys.readouterr().out
    back = KittiSequence(tmp_path, "00")
    direct = SyntheticSequence("night_city", 5, 16, 48, seed=0, drive="highway")
    np.testing.assert_allclose(back[4].pose, direct[4].pose, atol=1e-8)
    assert np.linalg.norm(direct[4].pose[:3, 3]) > 4 * 1.9  # highway speed: ≥ 1.9 m per frame
    text = (tmp_path / "sequences" / "00" / "covio.yaml").read_text()
    assert "drive: highway" in text


def test_unknown_drive_is_a_one_line_error(tmp_path, capsys) -> None:
    from covio.cli import main

    assert main(["synth", "--drive", "rally", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("covio synth: error: unknown drive 'rally'; built-in: city, highway")
