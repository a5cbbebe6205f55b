"""Build the documentation site into ``build/site`` (strict: any warning fails).

    pip install -e ".[dev,docs]"
    python docs/build.py

The notebooks are shown with their outputs: each is executed first, with the test suite's
small settings (``VGJAX_NOTEBOOK_QUICK=1``), into ``build/notebooks``, unless the test
suite already put a copy there that is newer than the notebook (``pytest`` with
``VGJAX_EXECUTED_NOTEBOOKS=build/notebooks``, as CI runs it).
"""

import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def execute_notebooks(folder: Path) -> None:
    import nbformat
    from nbclient import NotebookClient

    folder.mkdir(parents=True, exist_ok=True)
    os.environ["VGJAX_NOTEBOOK_QUICK"] = "1"
    os.environ.pop("MPLBACKEND", None)  # the kernel's inline backend: figures become outputs
    for book_path in sorted((ROOT / "notebooks").glob("*.ipynb")):
        target = folder / book_path.name
        if target.is_file() and target.stat().st_mtime >= book_path.stat().st_mtime:
            continue
        t0 = time.perf_counter()
        book = nbformat.read(book_path, as_version=4)
        NotebookClient(book, timeout=600, kernel_name="python3",
                       resources={"metadata": {"path": str(book_path.parent)}}).execute()
        tmp = target.with_suffix(".tmp")
        nbformat.write(book, tmp)
        tmp.replace(target)
        print(f"executed {book_path.name} in {time.perf_counter() - t0:.0f} s", flush=True)


def main() -> int:
    execute_notebooks(ROOT / "build" / "notebooks")
    os.environ.setdefault("NO_MKDOCS_2_WARNING", "1")  # mkdocs-material's banner about MkDocs 2.0
    return subprocess.call([sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(ROOT / "mkdocs.yml")],
                           cwd=ROOT)


if __name__ == "__main__":
    sys.exit(main())
