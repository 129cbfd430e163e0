"""Mutation score of the numeric core: how many small changes of the code its own fast tests notice.

mutmut (3.x, from PyPI) mutates one module at a time (an operator, a number, a comparison, a keyword argument,
a returned value...) and runs the tests that reach the mutated function; a mutant the tests pass with
*survived*. A surviving mutant is a gap in the tests, unless it is *equivalent* (behaves exactly like the
original: listed in EQUIVALENT below with the reason). Each module runs in a throwaway copy of the repository
(HEAD's files, or the working tree's with --tree), never in the checkout, so nobody else's tests see a
mutant. Slow (minutes to an hour a module on 2 cores) and not a test: run it idle, or under `nice -n 19`,
which it applies to itself anyway.

    nice -n 19 python -m benchmarks.mutation                 # every module below, in turn
    nice -n 19 python -m benchmarks.mutation grasp decode    # some of them
    # after new tests: only the earlier run's survivors (and no-tests and timed-out mutants) again, against
    # today's tests
    nice -n 19 python -m benchmarks.mutation grasp decode --workdir /tmp/mut --recheck

Writes benchmarks/results/mutation.json (merged per module, so modules can be run apart) and prints the
table: killed, survived (equivalent or not), timed out, no tests (a function none of the files reaches).

mutmut learns which tests reach a function by recording its calls while the tests run once in one process; a
jitted function is called only while it is traced, by the first test, so tests/conftest.py clears JAX's caches
before each test of that run (MUTANT_UNDER_TEST=stats) and every test that reaches it is counted.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import json
import os
import pathlib
import platform
import shutil
import subprocess
import sys
import tempfile
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
MUTMUT = "mutmut==3.8.1"
# module -> its own fast test files (what a change of the module should fail first)
MODULES = {
    "grasp": ["tests/test_grasp.py"],
    "decode": ["tests/test_decode.py"],
    "device_decode": ["tests/test_device_decode.py"],
    # frames: test_detect.py less its export tests (a torch/ONNX export and a subprocess each: minutes a mutant,
    # and the export's parity, not the frame's, is what they check), plus the input-spec and 16-bit TIFF tests
    # that live beside the export and fault tests
    "frames": ["tests/test_detect.py", *(f"--deselect=tests/test_detect.py::{t}" for t in (
                   "test_jax_and_torch_export_give_the_same_grasps",
                   "test_jax_torchscript_and_onnx_exports_detect_the_same_grasps",
                   "test_export_detects_in_a_process_without_jax", "test_an_export_runs_where_jax_cannot_be_imported",
                   "test_predict_on_a_real_cornell_sample")),
               *(f"tests/test_export.py::{t}" for t in (
                   "test_input_spec_defaults_are_the_training_defaults",
                   "test_a_recorded_input_spec_comes_before_the_config",
                   "test_input_spec_defaults_when_the_checkpoint_stores_no_config")),
               "tests/test_faults.py::test_a_16_bit_depth_tiff_reads_with_a_depth_scale_and_a_negative_scale_says_the_sign"],
    "paths": ["tests/test_transfer.py"],
    "transfer": ["tests/test_transfer.py"],
}
# mutmut's exit codes (mutmut/stats.py), as the statuses the table counts
STATUS = {1: "killed", 3: "killed", 0: "survived", 5: "no tests", 33: "no tests", 34: "skipped", 36: "timeout",
          24: "timeout", -24: "timeout", 152: "timeout", 255: "timeout", -11: "segfault", -9: "segfault",
          37: "caught by type check", None: "not checked"}
# Survivors that behave exactly like the original, by mutmut's name, with the reason (reviewed by hand: a
# change of the module renumbers its mutants, so an entry that no longer names a survivor is reported).
_EMPTY = "an empty input has no rows: every caller returns before it reads the trailing shape"
_BOUNDARY = ("decides only for a point within rounding of an edge of the other rectangle, which adds no area "
             "to the intersection (each of its corners is also an edge crossing)")
_EXACT = "differs only where two floats are exactly equal, which the rounding of the inputs never gives"
_CLIPPED = ("cv2.fillPoly clips to the image itself: the `seen` test only skips calls for rectangles wholly "
            "outside, and this one skips fewer")
EQUIVALENT: dict[str, str] = {
    "jaxgrasp.decode.x__gaussian__mutmut_8": "truncate=4.0 dropped: scipy's gaussian_filter defaults to 4.0",
    "jaxgrasp.decode.x_grasp_maps__mutmut_11": "logits kept in their dtype: foreground_probability casts them to "
                                               "float64 itself, and an argmax is the same in either",
    "jaxgrasp.decode.x_grasp_maps__mutmut_13": "as mutmut_11",
    "jaxgrasp.decode.x_peak_positions__mutmut_27": "maximum_filter's mode 'nearest' -> 'reflect': either border "
                                                   "repeats only pixels the clipped window holds already",
    "jaxgrasp.decode.x_peak_positions__mutmut_38": "None assigned into a bool array is stored as False",
    "jaxgrasp.decode.x_peak_positions__mutmut_41": "as mutmut_38",
    "jaxgrasp.decode.x_peak_positions__mutmut_78": "reshape(-2, 2): numpy takes any negative size as the unknown one",
    "jaxgrasp.grasp.x_class_to_angle__mutmut_4": "integer classes then take the whole-number path: they pass its "
                                                 "check, and its int64 cast keeps their values",
    "jaxgrasp.grasp.x_class_to_angle__mutmut_19": "classes kept as whole float64 numbers: the range check and the "
                                                  "angle come out the same",
    "jaxgrasp.grasp.x__as_rectangles__mutmut_3": "an empty list then takes the sequence-of-Grasps path, which also "
                                                 "gives (0, 4, 2)",
    "jaxgrasp.grasp.x__as_rectangles__mutmut_8": _EMPTY,
    "jaxgrasp.grasp.x__as_rectangles__mutmut_9": _EMPTY,
    "jaxgrasp.grasp.x_render_grasp_maps__mutmut_8": "an empty list then goes through _as_rectangles, which gives "
                                                    "(0, 4, 2) too",
    "jaxgrasp.grasp.x_render_grasp_maps__mutmut_17": _EMPTY,
    "jaxgrasp.grasp.x_render_grasp_maps__mutmut_18": _EMPTY,
    "jaxgrasp.grasp.x_render_grasp_maps__mutmut_141": "the look-up tables of an empty input are read at index 0 only",
    "jaxgrasp.grasp.x_render_grasp_maps__mutmut_147": "as mutmut_141",
    "jaxgrasp.grasp.x_render_grasp_maps__mutmut_109": "cv2.fillPoly's default lineType is LINE_8",
    "jaxgrasp.grasp.x_render_grasp_maps__mutmut_114": "as mutmut_109",
    "jaxgrasp.grasp.x_render_grasp_maps__mutmut_126": "a width is a hypot, never below 0: the lower clip never acts",
    "jaxgrasp.grasp.x_grasps_to_rectangles__mutmut_9": "a Grasp's fields are Python floats: the array is float64 "
                                                       "either way",
    "jaxgrasp.grasp.x_grasps_to_rectangles__mutmut_11": "as mutmut_9",
    "jaxgrasp.grasp.x_grasp_correct__mutmut_31": "mod pi: adding or subtracting pi/2 is the same",
    "jaxgrasp.grasp.x_grasp_correct__mutmut_35": _EXACT + " (30 degrees exactly passes through the 1e-9 tolerance)",
    "jaxgrasp.grasp.x_angle_to_class__mutmut_15": "k kept as a whole float: k + 1 cast to int32 is the same class",
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_23": "a zero-area `a` reversed is still zero-area: IoU 0 either way",
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_30": "as mutmut_23, for `bs`",
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_69": "a tolerance 4x larger for pairs under 2 px: " + _BOUNDARY,
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_71": "a tolerance of 1e-9 px^2 for every size: " + _BOUNDARY,
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_72": "as mutmut_71",
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_95": _EXACT,
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_96": "boundary corners left out: " + _BOUNDARY,
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_118": "edges walked backwards (p_i -> p_i-1): the same 4 segments",
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_130": "as mutmut_118, for `bs`",
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_142": _EXACT,
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_150": "the placeholder divides only where `ok` is False, and those "
                                                       "crossings are discarded",
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_170": _EXACT,
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_171": "crossings at t < 1e-9 left out: each is also the t = 1 end "
                                                       "of the previous edge",
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_172": _EXACT,
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_173": "crossings at t > 1 - 1e-9 left out: each is also the t = 0 "
                                                       "start of the next edge",
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_175": _EXACT,
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_176": "as mutmut_171, for u",
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_177": _EXACT,
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_178": "as mutmut_173, for u",
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_223": "a centre of fewer than 3 points is never used (count < 3: "
                                                       "area 0)",
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_245": "the order of points at the same angle about an interior "
                                                       "point: they are the same point of a convex boundary",
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_247": "argsort's default axis is the last, here 1",
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_248": "as mutmut_245",
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_251": "numpy reads the sort kind case-insensitively",
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_266": "take_along_axis's default axis is the last, here 1",
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_292": "a zero-area rectangle has a zero intersection: 0 / union "
                                                       "is 0 too",
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_293": "as mutmut_292",
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_294": "as mutmut_292",
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_296": "as mutmut_292",
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_298": "a union of 0 means both areas are 0, which `good` excludes",
    "jaxgrasp.grasp.x_rectangle_iou_many__mutmut_313": "the placeholder union is read only where `good` is False",
    "jaxgrasp.grasp.x_class_to_angle__mutmut_43": "np.radians of a 0-d array is a numpy float64 scalar, a float",
    "jaxgrasp.grasp.x__signed_area__mutmut_5": "every area goes through it: scaled by 3, the IoU (a ratio of them) "
                                               "and the signs it is tested for stay",
    "jaxgrasp.grasp.x_corners__mutmut_38": "np.stack of (N,) arrays: axis +1 is axis -1",
    "jaxgrasp.grasp.x_corners__mutmut_53": "as mutmut_38",
    **{f"jaxgrasp.grasp.x_rectangle_iou__mutmut_{i}": "both areas are > 0 past the early return, so the union is"
       for i in (113, 116, 118)},
    "jaxgrasp.grasp.x_rectangle_iou__mutmut_18": "a zero-area `a` reversed is still zero-area: IoU 0 either way",
    "jaxgrasp.grasp.x_rectangle_iou__mutmut_24": "as mutmut_18, for `b`",
    "jaxgrasp.grasp.x_rectangle_iou__mutmut_21": "Sutherland-Hodgman's subject polygon may wind either way: only the "
                                                 "clip polygon `b` must be anti-clockwise",
    **{f"jaxgrasp.grasp.x_rectangle_iou__mutmut_{i}": "a zero-area rectangle clipped or clipping gives a zero-area "
       "polygon: IoU 0 either way" for i in (30, 31, 33)},
    "jaxgrasp.grasp.x_rectangle_iou__mutmut_87": "a point exactly on the edge is added once less: it is the vertex "
                                                 "just added, and a repeated vertex adds no area",
    "jaxgrasp.grasp.x_wrap_angle__mutmut_14": "-pi/2 through the mod branch comes out -pi/2",
    "jaxgrasp.grasp.x_wrap_angle__mutmut_16": "pi/2 kept, then folded to -pi/2 by the guard below",
    "jaxgrasp.grasp.x_wrap_angle__mutmut_17": "the mod branch shifted by pi, which the guard below folds back",
    "jaxgrasp.grasp.x_wrap_angle__mutmut_22": "mod pi: t - pi/2 and t + pi/2 are the same",
    **{f"jaxgrasp.grasp.x_render_grasp_maps__mutmut_{i}": _CLIPPED for i in (80, 81, 82, 83, 86, 89, 94, 97)},
    **{f"jaxgrasp.grasp.x_render_grasp_maps__mutmut_{i}": "a rectangle whose extent ends exactly half a pixel "
       "outside covers no pixel centre: skipping it or not is the same" for i in (84, 88, 92, 96)},
    "jaxgrasp.transfer.x_plan__mutmut_63": "frozen_batchnorm called with no freeze patterns: they select no "
                                           "statistics, so it returns () as the skipped call does",
    **{f"jaxgrasp.frames.x_input_spec_from_config__mutmut_{i}": "InputSpec's default channels hold no 'rgb', nor "
       "this other string: use_rgb defaults to False either way" for i in (11, 12)},
    "jaxgrasp.frames.x_read_depth_file__mutmut_30": "np.load tests allow_pickle for truth: None refuses a pickle "
                                                    "as False does",
    "jaxgrasp.frames.x_read_depth_file__mutmut_32": "np.load's allow_pickle defaults to False",
    **{f"jaxgrasp.frames.xǁInputSpecǁfrom_dict__mutmut_{i}": "InputSpec.__post_init__ makes the channels a tuple "
       "itself" for i in (9, 13, 14)},
    "jaxgrasp.device_decode.x__window_max__mutmut_25": "the window 2d + 1 is odd and 2 * span even: `<=` and `<` "
                                                       "stop the doubling at the same span",
    **{f"jaxgrasp.device_decode.x__window_max__mutmut_{i}": "lax.slice_in_dim's start None is 0"
       for i in (34, 59)},
    **{f"jaxgrasp.device_decode.x__window_max__mutmut_{i}": "lax.slice_in_dim's limit None is the end, which the "
       "slice already ends at (each doubling shortens `cur` by its span)" for i in (44, 69)},
    "jaxgrasp.device_decode.x_decode_device__mutmut_34": "decode_arrays' own default dtype is float32",
    "jaxgrasp.device_decode.x_decode_device__mutmut_39": "dtype None is the default float, float64 inside the "
                                                         "enable_x64(True) around it",
    **{f"jaxgrasp.device_decode.x_find_peaks__mutmut_{i}": "-inf in another float dtype: the scores it pads are "
       "whole numbers below 2^25 or -inf, exact in float32 and float64 alike" for i in (21, 23)},
    **{f"jaxgrasp.device_decode.x_find_peaks__mutmut_{i}": "2^24 is exact in every float dtype and scaling by a "
       "power of two rounds nothing: the keys are the same numbers" for i in (29, 31)},
    "jaxgrasp.device_decode.x_find_peaks__mutmut_62": "with min_distance 0 the border band is empty: every pixel "
                                                      "is inside",
    "jaxgrasp.device_decode.x__smooth_at__mutmut_16": "one more offset makes a patch row and column that neither "
                                                      "pass reads (they read r + o for |o| <= r)",
    **{f"jaxgrasp.device_decode.x__smooth_at__mutmut_{i}": "JAX's gather clamps an index past the end to the last "
       "row or column, as the upper clip does (the lower clip, which negative indices need, is kept)"
       for i in (20, 23, 26, 31, 34, 37)},
    **{f"jaxgrasp.device_decode.x__smooth_at__mutmut_{i}": "the offsets reversed: _symmetric_sum adds take(-j) + "
       "take(j) with one weight, and a float sum of two terms is the same either way round" for i in (24, 35, 51, 59)},
    **{f"jaxgrasp.device_decode.x_gaussian_kernel__mutmut_{i}": "integer offsets: their squares are exact and the "
       "product with the float64 factor is float64 as before" for i in (10, 13)},
    **{f"jaxgrasp.device_decode.x_decode_arrays__mutmut_{i}": "a Python float becomes a weakly typed scalar, "
       "which takes the width map's dtype in the product as the cast did" for i in (86, 88)},
}


def cpu_model() -> str:
    cpuinfo = pathlib.Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def ensure_mutmut() -> None:
    if importlib.util.find_spec("mutmut") is None:
        print(f"benchmarks.mutation: mutmut is not installed; installing {MUTMUT} from PyPI "
              f"(pip install {MUTMUT})", flush=True)
        subprocess.run([sys.executable, "-m", "pip", "install", "-q", MUTMUT], check=True)


def copy_repository(dest: pathlib.Path, tree: bool) -> str:
    """HEAD's files (or, with `tree`, the working tree's tracked and unignored files) into `dest`; returns
    what was copied (a commit, or 'working tree at COMMIT')."""
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True,
                            check=True).stdout.strip()
    dest.mkdir(parents=True)
    if not tree:
        archive = subprocess.run(["git", "archive", "HEAD"], cwd=REPO, capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
        return commit
    names = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=REPO,
                           capture_output=True, check=True).stdout.decode().split("\0")
    for name in filter(None, names):
        source = REPO / name
        if source.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, dest / name)
    return f"working tree at {commit}"


def test_files(tests: list[str]) -> list[str]:
    """The test files a MODULES entry selects tests from (its items are pytest arguments: files, node ids, and
    --deselect=NODE options)."""
    return list(dict.fromkeys(t.split("::")[0] for t in tests if not t.startswith("-")))


def write_config(copy: pathlib.Path, module: str, tests: list[str]) -> None:
    """mutmut's [mutmut] section in setup.cfg (pyproject.toml has no [tool.mutmut], so it reads this)."""
    lines = ["[mutmut]", "source_paths=jaxgrasp", f"only_mutate=jaxgrasp/{module}.py",
             "also_copy=train",  # the commands some tests call (test_detect: train.predict)
             "pytest_add_cli_args_test_selection=" + "\n    ".join(tests),
             "pytest_add_cli_args=-p\n    no:cacheprovider\n    -p\n    no:randomly",
             "process_isolation=forkserver",  # JAX's threads: fork a clean server, not the stats process
             "use_git_change_detection=false", ""]
    (copy / "setup.cfg").write_text("\n".join(lines))


def exit_codes(copy: pathlib.Path, module: str) -> dict:
    meta = copy / "mutants" / "jaxgrasp" / f"{module}.py.meta"
    return json.loads(meta.read_text())["exit_code_by_key"] if meta.is_file() else {}


def run_module(module: str, tests: list[str], work: pathlib.Path, tree: bool, children: int,
               mode: str = "run", earlier: dict | None = None, only: list[str] | None = None) -> dict:
    """mode 'run': a fresh copy, every mutant; 'collect': the results of an earlier run in work/module;
    'recheck': in that copy, today's test files (of the working tree), and only the mutants that survived,
    had no tests or timed out run again (new tests can only kill more: the killed stay killed; a mutant that
    timed out because no test failed fast, a survivor that ran out of time, may now fail fast)."""
    copy = work / module
    if mode == "run":
        if copy.exists():
            return {"tests": tests, "error": f"{copy} holds an earlier run: remove it, or --recheck / --collect it"}
        source = copy_repository(copy, tree)
    else:
        if not exit_codes(copy, module):
            return {"tests": tests, "error": f"no earlier run of {module} in {copy} (run without --{mode} first)"}
        source = (earlier or {}).get("source", "an earlier copy")
    missing = [t for t in test_files(tests) if not (copy / t).is_file()]
    if missing:
        return {"tests": tests, "source": source, "error": f"test files not found: {missing}"}
    start = time.monotonic()
    log = work / f"{module}.log"
    command = [sys.executable, "-m", "mutmut", "run", "--max-children", str(children)]
    if mode == "run" and only:
        command += only  # mutmut runs the mutants these names (fnmatch patterns) select; the rest stay unchecked
    if mode == "recheck":
        for name in subprocess.run(["git", "ls-files", "tests"], cwd=REPO, capture_output=True, text=True,
                                   check=True).stdout.split():
            if (REPO / name).is_file():
                shutil.copy2(REPO / name, copy / name)
        again = [n for n, code in exit_codes(copy, module).items()
                 if STATUS.get(code) in ("survived", "no tests", "timeout")]
        # which tests reach which function: collected again, or mutmut keeps the earlier run's map (it adds only
        # tests with new names) and runs a survivor against none of the tests that could now kill it
        (copy / "mutants" / "mutmut-stats.json").unlink(missing_ok=True)
        command += again
        source = source.split("; survivors")[0]  # the latest recheck only
        source += f"; survivors, no-tests and timed-out mutants rechecked against the tests at {head()}"
    if mode == "run":
        write_config(copy, module, tests)  # (a recheck keeps the run's: another config invalidates its results)
    if mode != "collect":
        with open(log, "w") as out:
            proc = subprocess.run(command, cwd=copy, stdout=out, stderr=subprocess.STDOUT)
        if proc.returncode != 0:
            tail = log.read_text(errors="replace").replace("\r", "\n").splitlines()[-15:]
            return {"tests": tests, "source": source, "error": f"mutmut exited {proc.returncode}", "log_tail": tail}
    seconds = time.monotonic() - start
    codes = exit_codes(copy, module)
    by_status: dict[str, list[str]] = {}
    for name, code in sorted(codes.items()):
        by_status.setdefault(STATUS.get(code, "suspicious"), []).append(name)
    survived = by_status.get("survived", [])
    diffs = mutant_diffs(copy, module, survived)
    equivalent = {n: EQUIVALENT[n] for n in survived if n in EQUIVALENT}
    result = {"tests": tests, "source": source, "seconds": round(seconds), "mutants": len(codes),
            "counts": {k: len(v) for k, v in sorted(by_status.items())},
            "survived_equivalent": equivalent, "survived_real": {n: diffs[n] for n in survived if n not in equivalent},
            "timeout": by_status.get("timeout", []), "no_tests": by_status.get("no tests", []),
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")}
    only = only if mode == "run" else (earlier or {}).get("only")
    if only:
        result["only"] = only
    if mode == "recheck" and earlier and "counts" in earlier:
        result["before"] = earlier.get("before", {k: earlier[k] for k in ("source", "counts", "date", "seconds")})
    elif mode == "collect" and earlier and "before" in earlier:
        result["before"], result["source"] = earlier["before"], earlier["source"]
    return result


def head() -> str:
    return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True,
                          check=True).stdout.strip()


def mutant_diffs(copy: pathlib.Path, module: str, names: list[str]) -> dict[str, str]:
    """name -> the changed lines ('- ' original, '+ ' mutant), read from mutmut's mutated module, where each
    mutant is a copy of its function named `<function>__mutmut_<n>` beside `<function>__mutmut_orig`
    (what `mutmut show` prints, without starting mutmut once per mutant)."""
    import ast
    import difflib

    text = (copy / "mutants" / "jaxgrasp" / f"{module}.py").read_text()
    lines = text.splitlines()
    sources = {node.name: "\n".join(lines[node.lineno - 1:node.end_lineno]) for node in ast.walk(ast.parse(text))
               if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))}
    out = {}
    for name in names:
        function = name.rsplit(".", 1)[-1]
        orig = sources.get(function.rsplit("__mutmut_", 1)[0] + "__mutmut_orig")
        mutant = sources.get(function)
        if orig is None or mutant is None:
            out[name] = "(source not found)"
            continue
        mutant = mutant.replace(function, function.rsplit("__mutmut_", 1)[0] + "__mutmut_orig", 1)
        diff = difflib.unified_diff(orig.splitlines(), mutant.splitlines(), lineterm="", n=0)
        out[name] = "\n".join(f"{line[0]} {line[1:].strip()}" for line in diff
                              if line[:1] in "+-" and line[:3] not in ("+++", "---"))
    return out


def table(results: dict) -> str:
    rows = ["| module | tests | mutants | killed | survived (equivalent) | timed out | no tests | score |",
            "|---|---|---|---|---|---|---|---|"]
    for module, r in results.items():
        if "error" in r:
            rows.append(f"| {module} | {' '.join(r['tests'])} | not run: {r['error']} | | | | | |")
            continue
        c = r["counts"]
        killed, timeout = c.get("killed", 0), c.get("timeout", 0)
        survived, eq = c.get("survived", 0), len(r["survived_equivalent"])
        tested = killed + timeout + survived
        score = (killed + timeout + eq) / tested if tested else float("nan")
        files = " ".join(pathlib.Path(t).name for t in test_files(r["tests"]))
        rows.append(f"| {module} | {files} | {r['mutants']} | {killed} "
                    f"| {survived} ({eq}) | {timeout} | {c.get('no tests', 0)} | {score:.1%} |")
    return "\n".join(rows)


def before_after(results: dict) -> str:
    """Killed and survived (equivalent) of the first run and of the latest recheck, per module."""
    rows = ["| module | mutants | first run: killed / timed out / survived / no tests | after the new tests: "
            "killed / timed out / survived (equivalent) / no tests |", "|---|---|---|---|"]
    for module, r in results.items():
        if "before" not in r:
            continue
        b, c = r["before"]["counts"], r["counts"]
        first = " / ".join(str(b.get(k, 0)) for k in ("killed", "timeout", "survived", "no tests"))
        rows.append(f"| {module} | {r['mutants']} | {first} | {c.get('killed', 0)} / {c.get('timeout', 0)} / "
                    f"{c.get('survived', 0)} ({len(r['survived_equivalent'])}) / {c.get('no tests', 0)} |")
    return "\n".join(rows) if len(rows) > 2 else ""


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.mutation", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("modules", nargs="*", help=f"jaxgrasp modules (default: all of {', '.join(MODULES)})")
    p.add_argument("--tree", action="store_true", help="mutate a copy of the working tree, not of HEAD")
    p.add_argument("--max-children", type=int, default=os.cpu_count() or 2, help="mutants run at once")
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "mutation.json"))
    p.add_argument("--keep", action="store_true", help="keep the copies (to `mutmut browse` in them)")
    p.add_argument("--workdir", default=None, help="where the copies go (kept; default: a temporary folder)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--recheck", action="store_true", help="in --workdir's copies, run the survivors, the "
                      "no-tests and the timed-out mutants again against the working tree's tests (after adding tests)")
    p.add_argument("--only", nargs="+", metavar="GLOB", help="run only the mutants these names select "
                   "(fnmatch, e.g. 'jaxgrasp.device_decode.x_find_peaks*'): the others count as 'not checked'")
    mode.add_argument("--collect", action="store_true", help="only read the results of a run in --workdir")
    args = p.parse_args(argv)
    if (args.recheck or args.collect) and not args.workdir:
        p.error("--recheck and --collect read an earlier run: give its --workdir")
    unknown = sorted(set(args.modules) - set(MODULES))
    if unknown:
        p.error(f"unknown module(s) {', '.join(unknown)}: choose from {', '.join(MODULES)}")
    os.nice(max(0, 19 - os.nice(0)))
    ensure_mutmut()
    modules = args.modules or list(MODULES)
    out = pathlib.Path(args.out)
    report = json.loads(out.read_text()) if out.is_file() else {}
    report.update(machine=f"{cpu_model()}, {os.cpu_count()} cores", mutmut=MUTMUT)
    work = pathlib.Path(args.workdir or tempfile.mkdtemp(prefix="jaxgrasp-mutation-")).absolute()
    work.mkdir(parents=True, exist_ok=True)
    keep = args.keep or args.workdir is not None
    mode = "recheck" if args.recheck else "collect" if args.collect else "run"
    try:
        for module in modules:
            print(f"mutation: {module} against {' '.join(MODULES[module])} ({mode}) ...", flush=True)
            earlier = report.get("modules", {}).get(module)
            result = run_module(module, MODULES[module], work, args.tree, args.max_children, mode, earlier,
                                args.only)
            report.setdefault("modules", {})[module] = result
            out.parent.mkdir(parents=True, exist_ok=True)
            tmp = out.with_suffix(".json.tmp")
            tmp.write_text(json.dumps(report, indent=1) + "\n")
            os.replace(tmp, out)  # atomically, after each module: a long run keeps what it finished
            print(table({module: result}).splitlines()[-1], flush=True)
            for name, diff in result.get("survived_real", {}).items():
                print(f"  survived {name}:\n    " + diff.replace("\n", "\n    "))
    finally:
        if keep:
            print(f"mutation: copies kept in {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)
    print(table(report["modules"]))
    print(before_after(report["modules"]))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
