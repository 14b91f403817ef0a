"""The detector's inference precision (tracker/engine.py): chosen by the CPU's capabilities, forced by
config or environment, reported; the int8 graph gives the float32 keypoints on a rendered standoff view;
no detector constructor touches torch's thread count, and the CLI sets it."""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from insertkit.board.config import random_trial_set
from insertkit.tracker.engine import (
    INT8_FILE,
    PRECISION_ENV,
    PrecisionError,
    choose_precision,
    int8_module,
    int8_supported,
    load_int8_ranges,
    split_batches,
)
from insertkit.tracker.learned import WEIGHTS_DIR, LearnedConfig, LearnedDetector, load_net
from insertkit.tracker.nets import to_input
from insertkit.tracker.scene import placed_components
from insertkit.tracker.synth.scenes import make_cell, render_views, standoff_tcp, teleport

AMX = {"architecture": "x86_64", "avx2": True, "avx512_f": True, "amx_bf16": True}
AVX2 = {"architecture": "x86_64", "avx2": True}
ARM = {"architecture": "aarch64"}


def test_auto_picks_bf16_only_where_native_and_int8_on_other_x86():
    assert choose_precision("auto", True, AMX)[0] == "bfloat16"
    assert choose_precision("auto", True, {**AVX2, "avx512_bf16": True})[0] == "bfloat16"
    assert choose_precision("auto", True, AVX2)[0] == "int8"
    assert choose_precision("auto", False, AVX2) == (
        "float32",
        f"auto: no native bfloat16, and no {INT8_FILE} for these weights",
    )
    assert choose_precision("auto", True, ARM)[0] == "float32"
    assert choose_precision("float32", True, AMX) == ("float32", "forced")
    assert "emulates" in choose_precision("bfloat16", True, AVX2)[1]
    with pytest.raises(PrecisionError, match="x86-64 CPU with AVX2"):
        choose_precision("int8", True, ARM)
    with pytest.raises(PrecisionError, match=INT8_FILE):
        choose_precision("int8", False, AVX2)


@pytest.fixture(scope="module")
def views():
    trial = random_trial_set(43, 1, "sfp").trials[0]
    cell = make_cell(trial, seed=43)
    world_T_tcp = teleport(cell, standoff_tcp(cell, 0.02))
    rgb = render_views(cell).rgb
    module, port = trial.task.target_module_name, trial.task.port_name
    comp = trial.board.pose.to_matrix() @ placed_components(trial.board)[module][2]
    yield cell.spec.cameras, rgb, (world_T_tcp, comp, module, port)
    cell.close()


@pytest.mark.skipif(not int8_supported(), reason="no x86 int8 backend on this CPU")
def test_int8_keypoints_match_float32_on_a_rendered_view(views):
    cams, rgb, placement = views
    net = load_net()
    f32 = LearnedDetector(cams, net=net, config=LearnedConfig(precision="float32"))
    i8 = LearnedDetector(cams, net=net, config=LearnedConfig(precision="int8"))
    assert (f32.engine.precision, i8.engine.precision) == ("float32", "int8")
    assert i8.engine.describe()["backend"].startswith("torch") and i8.engine.describe()["cpu"]
    windows = f32.fine_windows(*placement, with_groups=True)
    diffs = []
    for a, b in zip(f32.fine(rgb, windows).values(), i8.fine(rgb, windows).values(), strict=True):
        for name, uv in zip(a.names, a.uv, strict=True):
            m = np.array([n == name for n in b.names], bool)
            if m.any():
                diffs.append(np.min(np.linalg.norm(b.uv[m] - uv, axis=1)))
    assert len(diffs) >= 30
    # Sub-pixel agreement; the fine pass's own error is ~0.3 px per axis.
    assert np.median(diffs) < 0.1 and np.percentile(diffs, 90) < 0.3


@pytest.mark.parametrize("precision", ["int8", "float32"])
def test_fine_windows_split_over_threads_give_the_whole_batchs_numbers(views, precision):
    if precision == "int8" and not int8_supported():
        pytest.skip("no x86 int8 backend on this CPU")
    cams, rgb, placement = views
    det = LearnedDetector(cams, net=load_net(), config=LearnedConfig(precision=precision))
    windows = det.fine_windows(*placement, with_groups=True)
    size = det.config.fine_crop
    crops = [rgb[n][w[1] : w[1] + size, w[0] : w[0] + size] for n in windows for w in windows[n]]
    x = to_input(torch.from_numpy(np.stack(crops)))
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        assert split_batches(len(crops)) == (2 if "OpenMP" in torch.__config__.parallel_info() else 1)
        with torch.inference_mode():
            whole, split = det.engine(x), det.engine(x, parallel=True)
        assert torch.get_num_threads() == 2  # the workers' single thread is theirs only
        torch.set_num_threads(1)
        assert split_batches(len(crops)) == 1
    finally:
        torch.set_num_threads(before)
    assert len(crops) >= 4
    if precision == "int8":
        assert torch.equal(whole, split)  # integer kernels: bit for bit
    else:
        torch.testing.assert_close(split, whole, rtol=1e-4, atol=1e-4)


@pytest.mark.skipif(not int8_supported(), reason="no x86 int8 backend on this CPU")
def test_the_traced_int8_graph_gives_the_fx_graphs_integers_at_every_size(views):
    cams, rgb, placement = views
    net = load_net()
    det = LearnedDetector(cams, net=net, config=LearnedConfig(precision="int8"))
    assert isinstance(det.engine.module, torch.jit.ScriptModule)
    fx = int8_module(net, load_int8_ranges(WEIGHTS_DIR / INT8_FILE, net.weights_sha256))
    windows = det.fine_windows(*placement)
    size = det.config.fine_crop
    fine = np.stack([rgb[n][y : y + size, x : x + size] for n in windows for x, y in windows[n]])
    coarse = np.stack([img[::8, ::8] for img in rgb.values()])  # another size and batch than the trace's
    with torch.inference_mode():
        for batch in (fine, coarse, fine[:1]):
            x = to_input(torch.from_numpy(np.ascontiguousarray(batch))).contiguous(
                memory_format=torch.channels_last
            )
            assert torch.equal(det.engine.module(x), fx(x))


def test_int8_ranges_belong_to_the_committed_weights():
    net = load_net()
    ranges = load_int8_ranges(WEIGHTS_DIR / INT8_FILE, net.weights_sha256)
    assert ranges is not None and ranges["images"] >= 100
    assert load_int8_ranges(WEIGHTS_DIR / INT8_FILE, "0" * 64) is None  # other weights: not used


def test_environment_forces_a_precision_and_a_bad_one_names_the_variable(views, monkeypatch):
    cams, _, _ = views
    net = load_net()
    monkeypatch.setenv(PRECISION_ENV, "float32")
    assert LearnedDetector(cams, net=net).engine.precision == "float32"
    monkeypatch.setenv(PRECISION_ENV, "fp8")
    with pytest.raises(PrecisionError, match=f"{PRECISION_ENV} is 'fp8'; use one of auto"):
        LearnedDetector(cams, net=net)


def test_no_detector_constructor_sets_the_thread_count(views):
    cams, _, _ = views
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        LearnedDetector(cams, config=LearnedConfig(precision="float32"))
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_cli_sets_the_thread_count_once_for_the_process():
    from insertkit.tools.threads import default_threads

    def threads_after(args: list[str]) -> int:
        code = (
            "from insertkit.tools.cli import main\n"
            "import torch\n"
            f"main({args!r})\n"
            "print('threads', torch.get_num_threads())\n"
        )
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
        return int(out.stdout.strip().rsplit(" ", 1)[1])

    assert threads_after(["--threads", "3", "policies"]) == 3
    assert threads_after(["policies"]) == default_threads() == max(1, min(4, len(os.sched_getaffinity(0))))
    bad = subprocess.run(
        [sys.executable, "-m", "insertkit.tools.cli", "--threads", "0", "policies"],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and bad.stderr.strip() == "insertkit: error: --threads 0: use 1 or more"


@pytest.mark.skipif(not int8_supported(), reason="no x86 int8 backend on this CPU")
@pytest.mark.filterwarnings("ignore:torch.quantize_per_tensor:UserWarning")
def test_the_quantized_group_norm_gives_the_float_round_trips_integers():
    from insertkit.tracker.engine import _QuantizedGroupNorm, quantized_engine

    torch.backends.quantized.engine = quantized_engine()
    g = torch.Generator().manual_seed(0)
    gn = torch.nn.GroupNorm(4, 64)
    with torch.no_grad():
        gn.weight.copy_(torch.randn(64, generator=g))
        gn.bias.copy_(torch.randn(64, generator=g))
    x = torch.randn(2, 64, 24, 24, generator=g).contiguous(memory_format=torch.channels_last)
    qx = torch.quantize_per_tensor(x, 0.03, 70, torch.quint8)
    ref = torch.quantize_per_tensor(gn(qx.dequantize()), 0.05, 64, torch.quint8).int_repr().int()
    out = _QuantizedGroupNorm(gn, 0.05, 64)(qx).int_repr().int()
    assert (out - ref).abs().max().item() <= 1 and (out != ref).float().mean().item() < 1e-3
