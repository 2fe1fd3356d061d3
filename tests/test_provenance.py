"""The record every results file carries: model hash, commit, machine, date."""

from __future__ import annotations

import datetime
import subprocess

import pytest

from covio.provenance import cpu_description, file_sha256, git_commit, machine_text, provenance


def test_file_sha256_is_the_standard_digest(tmp_path):
    path = tmp_path / "m.covz"
    path.write_bytes(b"abc")  # FIPS 180-2's first example
    assert file_sha256(path) == ("ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad")


def test_cpu_description_reads_name_family_and_flags(tmp_path):
    info = tmp_path / "cpuinfo"
    core = (
        "vendor_id\t: AuthenticAMD\ncpu family\t: 26\nmodel\t\t: 2\n"
        "model name\t: AMD EPYC\nstepping\t: 1\nflags\t\t: fpu avx512f amx_bf16\n"
    )
    info.write_text(f"processor\t: 0\n{core}\nprocessor\t: 1\n{core}")
    cpu = cpu_description(info)
    assert (cpu["model"], cpu["vendor"]) == ("AMD EPYC", "AuthenticAMD")
    assert (cpu["family"], cpu["model_number"], cpu["stepping"]) == (26, 2, 1)
    assert (cpu["amx_bf16"], cpu["avx512f"], cpu["avx512_bf16"]) == (True, True, False)
    line = machine_text({**cpu, "logical_cpus": 2, "host": "vm"})
    assert line == "AMD EPYC (family 26 model 2, 2 CPUs, AVX-512 yes, AMX-BF16 yes, host vm)"


def test_machine_text_of_an_older_record_leaves_out_what_it_does_not_hold():
    old = {"model": "AMD EPYC", "logical_cpus": 2, "amx_bf16": False, "host": "vm"}
    assert machine_text(old) == "AMD EPYC (2 CPUs, AMX-BF16 no, host vm)"


def test_cpu_description_of_an_unreadable_cpuinfo_names_no_family(tmp_path):
    cpu = cpu_description(tmp_path / "absent")
    assert cpu["family"] is None and cpu["amx_bf16"] is False


def _git(repo, *args):
    return subprocess.run(
        ["git", "-C", str(repo), *args], capture_output=True, text=True, check=True
    ).stdout.strip()


def test_git_commit_names_the_head_and_uncommitted_changes(tmp_path):
    try:
        _git(tmp_path, "init", "-q")
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("git is not available")
    (tmp_path / "a.txt").write_text("1")
    _git(tmp_path, "add", "a.txt")
    _git(tmp_path, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "one")
    assert git_commit(tmp_path) == {"commit": _git(tmp_path, "rev-parse", "HEAD"), "dirty": False}
    (tmp_path / "a.txt").write_text("2")
    assert git_commit(tmp_path)["dirty"] is True
    assert git_commit(tmp_path / "not-a-repo") == {"commit": None, "dirty": None}


def test_provenance_of_a_model_file_and_folder(tmp_path):
    model = tmp_path / "model.covz"
    model.write_bytes(b"abc")
    record = provenance(model)
    assert record["model"] == {"file": "model.covz", "bytes": 3, "sha256": file_sha256(model)}
    assert set(record) == {"model", "code", "machine", "date"}
    assert {"commit", "dirty", "covio", "torch"} <= set(record["code"])
    assert {"model", "amx_bf16", "host"} <= set(record["machine"])
    when = datetime.datetime.fromisoformat(record["date"])
    assert abs((datetime.datetime.now(datetime.UTC) - when).total_seconds()) < 60
    folder = tmp_path / "ckpt"
    folder.mkdir()
    (folder / "b.pt").write_bytes(b"abc")
    assert provenance(folder)["model"]["sha256"] == {"b.pt": file_sha256(model)}
    assert "model" not in provenance()


def test_provenance_of_the_shipped_model_hashes_the_packaged_file():
    from importlib import resources

    from covio.pretrained import SHIPPED

    record = provenance("shipped")
    packaged = resources.files("covio.pretrained").joinpath(SHIPPED)
    assert record["model"]["file"] == SHIPPED
    assert record["model"]["sha256"] == file_sha256(str(packaged))
