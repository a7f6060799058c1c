"""The benchmark's arithmetic, its records and its command line (the timings
are not tested)."""

import ast
import datetime
import json
import os
import pathlib
import re
import subprocess

import jax
import pytest

from vtl import bench
from vtl import provenance


def test_forward_macs_of_the_paper_network_by_hand():
  encoder = (97**2 * 64 * 32 + 45**2 * 64 * 32 * 32 + 21**2 * 16 * 32 * 32
             + 9**2 * 16 * 32 * 32)
  dense = 9 * 9 * 32 * 4 + 4 * 160
  # Transposed: input positions x kernel taps x in x out channels.
  decoder = (160 * 3 * 1 * 32 + 4 * 4 * 12 * 3 * 32 * 32
             + 4 * 4 * 25 * 16 * 32 * 32 + 5 * 5 * 46 * 16 * 32 * 3)
  assert bench.forward_macs() == encoder + dense + decoder
  assert 1.0e9 < bench.training_flops() < 1.05e9


def test_table_gives_ratios_against_torch_and_the_gemm_bound():
  def record(impl, members, rate):
    return {"impl": impl, "members": members, "samples_per_s": rate,
            "samples_per_s_min": rate - 1, "samples_per_s_max": rate + 1,
            "samples_per_s_per_member": rate / members, "peak_rss_mb": 100.0}

  gemm = 100 * bench.training_flops()  # a bound of 100 samples/s
  table = bench.format_table([record("torch", 8, 40.0), record("vtl", 8, 60.0),
                              record("vtl", 1, 30.0)], gemm)
  vtl8 = next(line for line in table.splitlines() if line.split()[:2] == ["vtl", "8"])
  assert vtl8.split()[5:7] == ["1.50x", "60%"]
  vtl1 = next(line for line in table.splitlines() if line.split()[:2] == ["vtl", "1"])
  assert vtl1.split()[5] == "-"  # no torch record at E = 1
  assert "= 100 samples/s" in table
  assert "versions" not in table  # the records name none


def test_table_ends_with_the_versions_and_cores_of_its_records():
  def record(impl, versions):
    return {"impl": impl, "members": 1, "samples_per_s": 10.0,
            "samples_per_s_min": 9.0, "samples_per_s_max": 11.0,
            "samples_per_s_per_member": 10.0, "peak_rss_mb": 100.0,
            "cpus": 2, "versions": versions}

  table = bench.format_table(
      [record("vtl", {"jax": "0.10.2", "numpy": "2.3.0"}),
       record("torch", {"jax": "0.10.2", "numpy": "2.3.0", "torch": "2.13.0"})],
      10 * bench.training_flops())
  assert table.splitlines()[-1] == (
      "jax 0.10.2, numpy 2.3.0, torch 2.13.0; 2 CPU cores")


def test_main_job_phases_add_up_to_its_wall_time():
  timings = {"data_s": 30.0, "epochs_s": [60.0, 45.0, 50.0, 47.0],
             "evaluations_s": [20.0, 12.0, 12.0, 15.0],
             "final_evaluation_s": 0.5, "total_s": 580.0,
             "latent_evaluation_s": 280.0}
  latent = {"classification_s": 225.0, "pca_s": 9.0, "untrained_s": 19.5,
            "total_s": 280.0}
  phases = bench.phases(timings, latent, wall_s=590.0)
  assert phases["compile_s_estimate"] == 60.0 - 47.0  # over the median epoch
  assert phases["training_s"] == 202.0 and phases["evaluation_s"] == 59.5
  assert (phases["latent_classification_s"], phases["latent_pca_s"],
          phases["latent_untrained_s"]) == (225.0, 9.0, 19.5)
  assert "latent_total_s" not in phases
  assert phases["other_s"] == pytest.approx(590.0 - (30 + 202 + 59.5 + 280))


def test_main_job_phases_without_a_latent_evaluation():
  timings = {"data_s": 1.0, "epochs_s": [3.0], "evaluations_s": [1.0],
             "final_evaluation_s": 0.0, "total_s": 5.0}
  phases = bench.phases(timings, {}, wall_s=6.0)
  assert phases["compile_s_estimate"] is None
  assert phases["epoch_s_median"] is None
  assert phases["latent_evaluation_s"] == 0.0
  assert phases["other_s"] == pytest.approx(1.0)


@pytest.mark.parametrize("args,message", [
    (["--impl", "vtl,jax"], "unknown implementation.*'jax'"),
    # The layers are vtl's one implementation; their definition is the tests'.
    (["--impl", "vtl_gemm,reference"],
     r"unknown implementation.*\['vtl_gemm', 'reference'\]"),
    (["--members", "1,0"], "ensemble sizes must be >= 1"),
    (["--members", "eight"], "comma-separated integers"),
    (["--steps", "0"], "at least 1"),
])
def test_bad_arguments_are_refused(args, message, capsys):
  with pytest.raises(SystemExit):
    bench.main(args)
  assert re.search(message, capsys.readouterr().err)


def test_one_vtl_record_on_the_paper_network():
  record = bench.bench_jax("vtl", members=2, steps=1, repeats=1, warmup=0)
  assert {"impl", "members", "samples_per_s", "samples_per_s_min",
          "samples_per_s_max", "peak_rss_mb"} <= set(record)
  assert (record["impl"], record["members"], record["batch_size"]) == ("vtl", 2, 15)
  assert record["samples_per_s"] > 0 and record["peak_rss_mb"] > 0
  assert record["samples_per_s_per_member"] == record["samples_per_s"] / 2
  assert record["versions"]["jax"] == jax.__version__
  assert "torch" not in record["versions"]  # only torch's records name it
  assert 1 <= record["cpus"] <= os.cpu_count()


def _fake_record(impl="vtl", members=1):
  return {"impl": impl, "members": members, "samples_per_s": 12.5,
          "samples_per_s_min": 12.0, "samples_per_s_max": 13.0,
          "samples_per_s_per_member": 12.5 / members, "peak_rss_mb": 900.0,
          "cpus": 2, "versions": {"jax": "0.10.2"}}


def test_a_record_set_names_its_commit_command_and_machine(tmp_path):
  plus_one = datetime.timezone(datetime.timedelta(hours=1))
  when = datetime.datetime(2025, 12, 16, 9, 30, 5, tzinfo=plus_one)
  records = [_fake_record(), {"impl": "main_job", "wall_s": 600.0}]
  git = {"commit": "0" * 40, "uncommitted_changes": False}
  result = bench.record_set(records, ["--impl", "vtl", "--main", "a b.py"],
                            git, now=when)
  assert set(result) == {"format_version", "date", "commit",
                         "uncommitted_changes", "command", "hostname",
                         "machine", "records"}
  assert result["format_version"] == bench.FORMAT_VERSION
  assert result["date"] == "2025-12-16T09:30:05+01:00"
  assert (result["commit"], result["uncommitted_changes"]) == ("0" * 40, False)
  assert result["command"] == "python -m vtl.bench --impl vtl --main 'a b.py'"
  machine = result["machine"]
  assert machine == dict(provenance.machine_state(), versions=machine["versions"])
  assert machine["cpus"] == provenance.usable_cpus()
  assert machine["versions"]["jax"] == jax.__version__
  assert result["records"] == records

  path = tmp_path / "new" / "bench.json"
  bench.write_record_set(path, result)
  assert bench.read_record_set(path) == result
  assert json.loads(path.read_text())["records"][1] == {"impl": "main_job",
                                                        "wall_s": 600.0}
  # Format 1 kept the cores and versions at the top and no CPU: read as a
  # machine whose CPU is unknown.
  first = {k: v for k, v in result.items() if k != "machine"}
  first.update(format_version=1, cpus=2, versions={"jax": "0.4.0"})
  bench.write_record_set(tmp_path / "first.json", first)
  read = bench.read_record_set(tmp_path / "first.json")
  assert read["format_version"] == bench.FORMAT_VERSION == 2
  assert (read["machine"]["cpu"], read["machine"]["cpus"],
          read["machine"]["versions"]) == (None, 2, {"jax": "0.4.0"})
  assert "cpus" not in read and read["records"] == records
  # The bare list of records earlier versions wrote is refused, not misread.
  old = tmp_path / "old.json"
  old.write_text(json.dumps(records))
  with pytest.raises(ValueError, match="not a vtl.bench record set"):
    bench.read_record_set(old)


def test_default_paths_are_dated_per_host_and_never_overwrite(tmp_path):
  when = datetime.datetime(2025, 12, 16, 23, 59)
  first = bench.default_json_path(when, "node-3.lab", tmp_path)
  assert first == tmp_path / "2025-12-16-node-3.lab.json"
  first.write_text("{}")
  second = bench.default_json_path(when, "node-3.lab", tmp_path)
  assert second == tmp_path / "2025-12-16-node-3.lab-2.json"
  assert bench.default_json_path(when, "a b/c", tmp_path).name == (
      "2025-12-16-a_b_c.json")


def _git(directory, *args):
  return subprocess.run(["git", "-C", str(directory), *args],
                        capture_output=True, text=True, check=True).stdout


def test_git_state_is_the_checked_out_commit_or_none(tmp_path):
  # Not a repository.
  assert provenance.git_state(tmp_path) == {"commit": None,
                                       "uncommitted_changes": None}
  _git(tmp_path, "init", "-q")
  (tmp_path / "f.txt").write_text("one\n")
  _git(tmp_path, "add", "f.txt")
  _git(tmp_path, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm",
       "one")
  head = _git(tmp_path, "rev-parse", "HEAD").strip()
  assert re.fullmatch(r"[0-9a-f]{40}", head)
  assert provenance.git_state(tmp_path) == {"commit": head,
                                       "uncommitted_changes": False}
  (tmp_path / "scratch.txt").write_text("untracked files do not count\n")
  assert not provenance.git_state(tmp_path)["uncommitted_changes"]
  (tmp_path / "f.txt").write_text("two\n")
  assert provenance.git_state(tmp_path) == {"commit": head,
                                       "uncommitted_changes": True}


X86_CPUINFO = """processor\t: 0
vendor_id\t: GenuineIntel
model name\t: Intel(R) Xeon(R) Platinum 8480C
flags\t\t: fpu sse4_2 avx avx2 fma avx512f avx512bw amx_bf16 ht

processor\t: 1
model name\t: another core, not read
flags\t\t: fpu
"""
ARM_CPUINFO = """processor\t: 0
BogoMIPS\t: 50.00
Features\t: fp asimd evtstrm aes sve sve2
CPU part\t: 0xd4f
"""


def test_the_machine_is_the_cpus_model_and_vector_features():
  assert provenance._cpuinfo(X86_CPUINFO) == (
      "Intel(R) Xeon(R) Platinum 8480C",
      ["sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw", "amx_bf16"])
  assert provenance._cpuinfo(ARM_CPUINFO) == (None, ["asimd", "sve", "sve2"])
  here = provenance.machine_state()
  assert set(here) == {"cpu", "cpu_features", "cpus", "system", "versions",
                       "xla_flags"}
  assert here["cpus"] == provenance.usable_cpus() >= 1
  assert set(here["versions"]) == set(provenance.VERSIONED)


def test_main_writes_its_records_to_the_dated_file(tmp_path, monkeypatch,
                                                   capsys):
  def fake_worker(argv):
    if argv[:2] == ["--worker", "gemm"]:
      return {"gemm_flops_per_s": 100 * bench.training_flops()}
    return _fake_record(argv[1], int(argv[3]))

  monkeypatch.setattr(bench, "_run_worker", fake_worker)
  monkeypatch.setattr(provenance, "git_state", lambda: {
      "commit": "f" * 40, "uncommitted_changes": True})
  monkeypatch.chdir(tmp_path)
  bench.main(["--impl", "vtl,vtl_bf16", "--members", "1,2"])
  written = list((tmp_path / "docs" / "benchmarks").glob("*.json"))
  assert len(written) == 1
  assert re.fullmatch(r"\d{4}-\d{2}-\d{2}-.+\.json", written[0].name)
  result = bench.read_record_set(written[0])
  assert (result["commit"], result["uncommitted_changes"]) == ("f" * 40, True)
  assert result["command"] == (
      "python -m vtl.bench --impl vtl,vtl_bf16 --members 1,2")
  assert [(r["impl"], r["members"]) for r in result["records"]] == [
      ("vtl", 1), ("vtl", 2), ("vtl_bf16", 1), ("vtl_bf16", 2)]
  assert result["records"][0]["gemm_bound_fraction"] == pytest.approx(0.125)
  relative = pathlib.Path("docs", "benchmarks", written[0].name)
  assert f"records written to {relative}" in capsys.readouterr().err
  bench.main(["--impl", "vtl", "--members", "1", "--json", "mine.json"])
  mine = bench.read_record_set(tmp_path / "mine.json")
  assert [r["impl"] for r in mine["records"]] == ["vtl"]


def _imports(path):
  """Modules `path` imports anywhere in the file (``from a import b`` gives
  ``a`` and ``a.b``)."""
  names = set()
  for node in ast.walk(ast.parse(path.read_text())):
    if isinstance(node, ast.Import):
      names |= {a.name for a in node.names}
    elif isinstance(node, ast.ImportFrom) and node.module:
      names.add(node.module)
      names |= {f"{node.module}.{a.name}" for a in node.names}
  return names


def test_only_the_torch_reference_imports_torch_and_only_the_bench_it():
  package = pathlib.Path(bench.__file__).parent
  importers = {}  # module (and its top-level package) -> files importing it
  for path in sorted(package.rglob("*.py")):
    for name in _imports(path):
      for module in {name, name.split(".")[0]}:
        importers.setdefault(module, set()).add(
            path.relative_to(package).as_posix())
  assert importers["torch"] == {"torch_reference.py"}
  assert importers["vtl.torch_reference"] == {"bench.py"}
