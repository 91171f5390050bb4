import subprocess
import sys


def test_core_imports_nothing_else_of_arfm_and_not_lerobot():
    code = (
        "import sys; from arfm.core import *; "  # every public name loaded, not just the package
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('arfm', 'lerobot', 'metaworld', 'mujoco')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    modules = eval(out.stdout)
    assert modules, "arfm.core did not import"
    assert all(m == "arfm" or m.startswith("arfm.core") for m in modules), modules
