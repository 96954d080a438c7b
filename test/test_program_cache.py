"""The saved-program layer (`pbctune._util._program_cache`): keys that cannot confuse two programs.

A saved program is reused only under a key that determines the traced program; these tests attack the
key (constants, arrays, shapes, dtypes, closures and code that differ must give different keys; the same
program in another process must give the same key), and check that what the layer cannot describe or
save runs through `equinox.filter_jit` with the same numbers.
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pbctune
from pbctune._util import _program_cache as pc
from pbctune._util import _program_key as pk


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setattr(pc, "program_folder", lambda: str(tmp_path))
    pc.STATS.clear()
    return tmp_path


def _saved(folder):
    return sorted(f for f in os.listdir(folder) if f.endswith(".jaxexport"))


def _scaled(a, x):  # a module-level function of the test file: not keyable (user code)
    return a * x


def _key(fun, *args):
    cj = pc._CachedJit(fun, False)
    leaves, treedef = jax.tree_util.tree_flatten((args, {}))
    dyn = [i for i, x in enumerate(leaves) if pc.eqx.is_array(x)]
    static = tuple((i, type(x), x) for i, x in enumerate(leaves) if i not in set(dyn))
    return cj._key(treedef, static, tuple(pk.aval(leaves[i]) for i in dyn))


def test_saved_program_is_reused_with_the_same_numbers(folder):
    fun = functools.partial(jnp.matmul, np.array([[1.0, 2.0], [3.0, 4.0]]))
    x = np.array([0.5, -1.5])
    first = pc.cached_jit(fun)(x)
    assert _saved(folder) and any("exported" in k for k in pc.STATS)
    pc.STATS.clear()
    again = pc.cached_jit(fun)(x)  # a new wrapper: nothing in memory, the file is read
    assert any("loaded" in k for k in pc.STATS) and not any("exported" in k for k in pc.STATS)
    np.testing.assert_array_equal(np.asarray(first), np.asarray(again))
    np.testing.assert_array_equal(np.asarray(first), np.array([[1.0, 2.0], [3.0, 4.0]]) @ x)


@pytest.mark.parametrize(
    "other",
    [
        functools.partial(jnp.matmul, np.array([[1.0, 2.0], [3.0, 4.000000000000001]])),  # one ulp in a constant
        functools.partial(jnp.matmul, np.array([[1.0, 2.0], [3.0, 4.0]], dtype=np.float32)),  # its dtype
        functools.partial(jnp.matmul, np.array([[1.0, 2.0], [3.0, 4.0]]).T),  # its layout
        functools.partial(jnp.subtract, np.array([[1.0, 2.0], [3.0, 4.0]])),  # another function
    ],
)
def test_keys_differ_whenever_the_program_can(other):
    base = functools.partial(jnp.matmul, np.array([[1.0, 2.0], [3.0, 4.0]]))
    x = np.array([0.5, -1.5])
    assert _key(base, x) is not None and _key(other, x) is not None
    assert _key(base, x) != _key(other, x)


def test_keys_differ_for_shapes_dtypes_static_values_and_trees():
    base = functools.partial(jnp.multiply, 2.0)
    x = np.ones(3)
    k = _key(base, x)
    assert k is not None
    assert k == _key(functools.partial(jnp.multiply, 2.0), np.zeros(3))  # values of dynamic arrays do not matter
    assert k != _key(base, np.ones(4))
    assert k != _key(base, np.ones(3, dtype=np.float32))
    assert k != _key(functools.partial(jnp.multiply, 2), x)  # an int against a float
    assert k != _key(functools.partial(jnp.multiply, 2.0000000000000004), x)  # one ulp
    assert k != _key(base, (x,))  # another argument tree


def test_closure_cells_defaults_and_code_are_part_of_a_function_key():
    from pbctune._util import _batch

    desc = pk.describe(_batch.pow2_bucket)
    assert desc == pk.describe(_batch.pow2_bucket) and desc[0] == "fn"
    code = pk.code_hash(_batch.pow2_bucket.__code__)
    assert code != pk.code_hash(_batch.chunks.__code__)

    def make(c):
        return lambda y: y * c

    # a function of this test file is user code: never keyable, whatever it closes over
    with pytest.raises(pk.Unkeyable):
        pk.describe(make(1.0))
    # a keyable function's closure cells are described by content
    one, two = (
        pk.describe(functools.partial(jnp.add, np.array([1.0]))),
        pk.describe(functools.partial(jnp.add, np.array([2.0]))),
    )
    assert one != two


def test_user_code_runs_without_the_saved_layer(folder):
    out = pc.cached_jit(_scaled)(np.array(3.0), np.arange(4.0))
    np.testing.assert_array_equal(np.asarray(out), 3.0 * np.arange(4.0))
    assert not _saved(folder)
    assert any("unkeyable" in k for k in pc.STATS)


def test_calls_inside_a_trace_and_unsavable_programs_fall_back(folder):
    fun = pc.cached_jit(functools.partial(jnp.multiply, 3.0))
    out = jax.vmap(fun)(jnp.arange(3.0))  # called inside a trace: filter_jit
    np.testing.assert_array_equal(np.asarray(out), 3.0 * np.arange(3.0))
    assert not _saved(folder)
    # a host callback cannot be saved: the call runs through filter_jit, and a marker stops later retries
    unsavable = pc.cached_jit(jax.pure_callback)
    args = (functools.partial(np.add, 1.0), jax.ShapeDtypeStruct((2,), jnp.float64), np.zeros(2))
    np.testing.assert_array_equal(np.asarray(unsavable(*args)), np.ones(2))
    assert not _saved(folder)
    assert any("not exportable" in k for k in pc.STATS)
    assert any(f.endswith(".unsavable") for f in os.listdir(folder))
    pc.STATS.clear()
    np.testing.assert_array_equal(np.asarray(pc.cached_jit(jax.pure_callback)(*args)), np.ones(2))
    assert not any("not exportable" in k for k in pc.STATS)  # the marker was read: no second export attempt


def test_a_damaged_file_is_removed_and_traced_again(folder):
    fun = functools.partial(jnp.add, np.array([1.0, 2.0]))
    x = np.array([10.0, 20.0])
    pc.cached_jit(fun)(x)
    (name,) = _saved(folder)
    (folder / name).write_bytes(b"not a program")
    pc.STATS.clear()
    out = pc.cached_jit(fun)(x)
    np.testing.assert_array_equal(np.asarray(out), [11.0, 22.0])
    assert any("exported" in k for k in pc.STATS)
    assert (folder / name).read_bytes() != b"not a program"


def _executables(folder):
    return sorted(f for f in os.listdir(folder) if f.endswith(".xlaexe"))


def test_the_compiled_executable_is_saved_per_cpu_and_loaded(folder, monkeypatch):
    """A second process neither traces nor lowers: it loads the executable compiled for its CPU."""
    fun = functools.partial(jnp.multiply, np.array([2.0, -3.0]))
    x = np.array([1.5, 4.0])
    first = np.asarray(pc.cached_jit(fun)(x))
    (exe,) = _executables(folder)
    (saved,) = _saved(folder)
    assert exe == saved.removesuffix(".jaxexport") + f"-{pc.cpu_fingerprint()}.xlaexe"
    pc.STATS.clear()
    again = np.asarray(pc.cached_jit(fun)(x))
    assert any("executable loaded" in k for k in pc.STATS)
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(first, [3.0, -12.0])
    # another CPU: the executable is not used; the exported program is compiled (where the persistent
    # cache has its compilation, nothing is saved: XLA re-serializes such executables without their code)
    monkeypatch.setattr(pc, "cpu_fingerprint", lambda: "0" * 16)
    pc.STATS.clear()
    np.testing.assert_array_equal(np.asarray(pc.cached_jit(fun)(x)), first)
    assert not any("executable loaded" in k for k in pc.STATS) and any(k.endswith(" loaded") for k in pc.STATS)
    saved_for_other = [f for f in _executables(folder) if f != exe]
    assert len(saved_for_other) == (0 if any("persistent cache" in k for k in pc.STATS) else 1)
    # a damaged executable is removed, and the exported program runs instead
    (folder / exe).write_bytes(b"not an executable")
    monkeypatch.undo()
    monkeypatch.setattr(pc, "program_folder", lambda: str(folder))
    pc.STATS.clear()
    np.testing.assert_array_equal(np.asarray(pc.cached_jit(fun)(x)), first)
    assert not any("executable loaded" in k for k in pc.STATS)
    assert not (folder / exe).exists() or (folder / exe).read_bytes() != b"not an executable"


_RESAVE_CHILD = """
import functools, sys, jax, numpy as np
import pbctune
from pbctune._util import _program_cache as pc
if sys.argv[1] == "unguarded":  # what the layer would do without its check: re-serialize a cache hit
    jax.monitoring.unregister_event_listener(pc._on_event)
x = np.linspace(0.0, 1.0, 16)
y = pc.cached_jit(functools.partial(jax.numpy.convolve, x))(np.sin(x))  # library code: keyable
print(repr(np.asarray(y).tolist()))
import re
states = "executable not saved|executable failed|executable loaded|exported|loaded|unkeyable|not exportable"
print(sorted(re.search(rf" ({states})(:|$)", k).group(1) for k in pc.STATS))
"""


def test_no_executable_is_saved_from_the_persistent_cache_and_a_broken_one_is_replaced(tmp_path):
    """XLA:CPU re-serializes an executable read from the persistent cache without its code; calling it
    then fails (``NOT_FOUND: Function ... not found``). The layer saves only fresh compilations, and an
    executable that fails on its first call is deleted and the exported program runs instead.
    """
    env = {**os.environ, "PBCTUNE_CACHE_DIR": str(tmp_path)}
    folder = tmp_path / "exports"

    def child(mode="guarded"):
        out = subprocess.run(
            [sys.executable, "-c", _RESAVE_CHILD, mode], capture_output=True, text=True, env=env, check=True
        ).stdout.splitlines()
        return out[0], eval(out[1])  # noqa: S307 - our own child's printed list

    x = np.linspace(0.0, 1.0, 16)
    numbers, stats = child()  # fresh: exported, compiled and saved
    assert stats == ["exported"] and len(_executables(folder)) == 1
    np.testing.assert_allclose(eval(numbers), np.convolve(x, np.sin(x)), rtol=1e-13, atol=1e-15)  # noqa: S307
    for f in _executables(folder):
        os.remove(folder / f)
    numbers2, stats = child()  # the compilation comes from the persistent cache: not saved
    assert stats == ["executable not saved", "loaded"] and not _executables(folder)
    assert numbers2 == numbers
    numbers3, stats = child("unguarded")  # saved anyway, as the layer must not
    assert stats == ["loaded"] and len(_executables(folder)) == 1 and numbers3 == numbers
    numbers4, stats = child()  # loaded: if it fails, it is deleted and the exported program gives the numbers
    assert numbers4 == numbers
    if "executable failed" in stats:
        assert stats == ["executable failed", "executable loaded", "loaded"] and not _executables(folder)
    else:  # an XLA that re-serializes cache hits with their code
        assert stats == ["executable loaded", "loaded"]


def test_the_cpu_fingerprint_is_stable_and_short():
    assert pc.cpu_fingerprint() == pc.cpu_fingerprint.__wrapped__()
    assert len(pc.cpu_fingerprint()) == 16 and int(pc.cpu_fingerprint(), 16) >= 0


def test_off_switch(monkeypatch):
    monkeypatch.setenv(pc.PROGRAM_ENV, "off")
    assert pc.program_folder() is None
    np.testing.assert_array_equal(np.asarray(pc.cached_jit(functools.partial(jnp.add, 1.0))(np.zeros(2))), np.ones(2))


_CHILD = """
import numpy as np, jax
import pbctune
from pbctune._util import _program_cache as pc
from pbctune._util import _program_key as pk
from pbctune._simulate._simulate import _eval_field, closed_loop_field
fn = closed_loop_field(pbctune.pid_pbc(pbctune.models.pendulum(), kp=[4.0], ki=[2.0], kd=[0.5]), "plant")
leaves, treedef = jax.tree_util.tree_flatten(((fn, np.zeros((4, 2))), {}))
dyn = [i for i, x in enumerate(leaves) if pc.eqx.is_array(x)]
static = tuple((i, type(x), x) for i, x in enumerate(leaves) if i not in set(dyn))
print(pc._CachedJit(_eval_field.fun, False)._key(treedef, static, tuple(pk.aval(leaves[i]) for i in dyn)))
A = np.array([[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]])
x = pc.cached_jit(jax.numpy.linalg.solve)(A, np.ones(3))  # a LAPACK call in a saved program
assert np.allclose(A @ np.asarray(x), 1.0)
print(sorted(k.split(" ", 1)[1] for k in pc.STATS))
"""


def _field(**model):
    from pbctune._simulate._simulate import closed_loop_field

    return closed_loop_field(pbctune.pid_pbc(pbctune.models.pendulum(**model), kp=[4.0], ki=[2.0], kd=[0.5]), "plant")


def test_the_same_program_has_the_same_key_in_another_process(tmp_path):
    """Keys come from content, never from addresses or reference counts (marshal's output had those).

    The second process also runs a LAPACK solve from a loaded program: without `_prepare_linalg` that
    crashed the process (jaxlib initializes LAPACK only when it lowers a linear-algebra primitive).
    """
    from pbctune._simulate._simulate import _eval_field

    env = {**os.environ, "PBCTUNE_CACHE_DIR": str(tmp_path)}
    runs = [
        subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True, env=env, check=True).stdout
        for _ in range(2)
    ]
    keys = [r.split("\n")[0].strip() for r in runs]
    first, second = (eval(r.split("\n")[1]) for r in runs)  # noqa: S307 - our own child's printed list
    assert first and set(first) == {"exported"}  # the model check, the loop's offset and the solve
    # the exported program and, for this CPU, its compiled executable
    assert second == ["executable loaded"] * len(first) + ["loaded"] * len(first)
    mine = _key(_eval_field.fun, _field(), np.zeros((4, 2)))
    assert mine is not None and keys == [mine, mine]


def test_saved_programs_give_filter_jit_s_numbers_for_two_models(folder):
    """Two pendulums with other masses: whether the mass is an array leaf or part of the key, each call
    must give the numbers of its own model."""
    from pbctune._simulate._simulate import _eval_field

    X = np.random.default_rng(0).uniform(-1, 1, (8, 2))
    light, heavy = _field(), _field(m=1.7)
    for fn in (light, heavy, light):
        np.testing.assert_array_equal(np.asarray(_eval_field(fn, X)), np.asarray(_eval_field.jitted(fn, X)))
    assert not np.array_equal(np.asarray(_eval_field(light, X)), np.asarray(_eval_field(heavy, X)))
    assert _saved(folder)
    fresh = pc._CachedJit(_eval_field.fun, False)  # nothing in memory: both read from the files
    np.testing.assert_array_equal(np.asarray(fresh(heavy, X)), np.asarray(_eval_field.jitted(heavy, X)))
    np.testing.assert_array_equal(np.asarray(fresh(light, X)), np.asarray(_eval_field.jitted(light, X)))


def test_no_saved_program_inside_a_trace_even_on_constants(folder):
    """Inside make_jaxpr (the rigorous interpreter's entry) a call on constants must inline its program:
    a ``call_exported`` primitive would hide it from the interval rules."""
    system = pbctune.models.pendulum()
    jaxpr = jax.make_jaxpr(lambda x: system.M(np.array([0.3])) * x)(1.0)
    assert "call_exported" not in str(jaxpr)
    fun = pc.cached_jit(functools.partial(jnp.multiply, 2.0))
    assert "call_exported" not in str(jax.make_jaxpr(lambda x: fun(np.ones(2)) * x)(1.0))
    assert not _saved(folder)
    np.testing.assert_allclose(np.asarray(system.M(np.array([0.3]))), np.asarray(system._M(jnp.array([0.3]))))


def test_a_custom_jvp_rule_is_part_of_the_key():
    """Two custom_jvp functions with the same primal and other derivative rules trace other programs under grad."""
    one, two = jax.custom_jvp(jnp.sin), jax.custom_jvp(jnp.sin)
    one.defjvp(functools.partial(jnp.add, 1.0))  # (keyable stand-ins: only the key is compared)
    two.defjvp(functools.partial(jnp.add, 2.0))
    assert pk.describe(one) != pk.describe(two)
    assert pk.describe(one) == pk.describe(one)


def test_tracing_checks_as_nan_does_not_leak_into_later_traces():
    """equinox's jitted check is keyed on its explicit mode: a later trace still raises."""
    import equinox as eqx

    with pc._equinox_checks("nan"):
        jax.make_jaxpr(lambda x: eqx.error_if(x, x > 0, "must be <= 0"))(jnp.ones(3))
    with pytest.raises(Exception, match="must be <= 0"):
        jax.block_until_ready(eqx.filter_jit(lambda x: eqx.error_if(x, x > 0, "must be <= 0"))(jnp.ones(3)))


def test_checks_as_nan_hold_in_the_tracing_thread_only():
    """While one thread traces with NaN checks, a trace in another thread keeps checks that raise."""
    import threading

    import equinox as eqx

    inside, done = threading.Event(), threading.Event()

    def nan_tracer():
        with pc._equinox_checks("nan"):
            inside.set()
            done.wait(20)

    t = threading.Thread(target=nan_tracer)
    t.start()
    try:
        assert inside.wait(20)
        with pytest.raises(Exception, match="must be <= 1"):
            jax.block_until_ready(eqx.filter_jit(lambda x: eqx.error_if(x, x > 1, "must be <= 1"))(jnp.full(3, 2.0)))
        with pc._equinox_checks("nan"):  # in this thread, now: NaN instead of the error
            out = eqx.filter_jit(lambda x: eqx.error_if(x, x > 2, "must be <= 2"))(jnp.full(3, 3.0))
        assert np.isnan(np.asarray(out)).all()
    finally:
        done.set()
        t.join()


def test_objects_with_hidden_state_numpy_scalars_weak_types_and_sets():
    import operator

    with pytest.raises(pk.Unkeyable):
        pk.describe(operator.itemgetter(0))  # a C object: its index is invisible to vars()
    with pytest.raises(pk.Unkeyable):
        pk.describe({"a", "b"})  # iteration order of strings differs between processes
    assert pk.describe(slice(0, 1)) != pk.describe(slice(0, 2))
    assert pk.describe(np.float64(2.0)) != pk.describe(2.0)
    assert pk.describe(jnp.asarray(2.0)) != pk.describe(jax.lax.convert_element_type(2.0, jnp.float64))
    assert pk.describe({"a": 1, "b": 2}) != pk.describe({"b": 2, "a": 1})  # a trace may iterate in order


def test_weakly_typed_outputs_are_not_saved(folder):
    """A loaded program returns strongly typed outputs, which would change later dtype promotion."""
    x = jnp.asarray(3.0)
    fun = pc.cached_jit(functools.partial(jnp.multiply, 2.0))
    out = fun(x)
    ref = pc.eqx.filter_jit(functools.partial(jnp.multiply, 2.0))(x)
    assert ref.weak_type and out.weak_type  # the same dtype semantics as filter_jit
    assert not _saved(folder) and any("not exportable" in k for k in pc.STATS)


class _Slotted:
    __slots__ = ("__hidden", "shown")  # a mangled slot (stored as _Slotted__hidden) and a plain one

    def __init__(self, hidden, shown):
        self.__hidden = hidden
        self.shown = shown


class _OneSlot:
    __slots__ = "value"  # a string: one slot, not five

    def __init__(self, value):
        self.value = value


def test_slots_are_described_by_content_mangled_or_not(monkeypatch):
    monkeypatch.setattr(pk, "_KEYABLE_ROOTS", pk._KEYABLE_ROOTS | {__name__.split(".")[0]})
    assert pk.describe(_Slotted(1.0, 2.0)) != pk.describe(_Slotted(3.0, 2.0))  # the mangled slot counts
    assert pk.describe(_Slotted(1.0, 2.0)) != pk.describe(_Slotted(1.0, 4.0))
    assert pk.describe(_OneSlot(1.0)) != pk.describe(_OneSlot(2.0))
    assert pk.describe(_Slotted(1.0, 2.0)) == pk.describe(_Slotted(1.0, 2.0))
