"""MkDocs hook: the site's pages that live outside ``docs/``.

- ``index.md`` is the repository's README;
- the README's figures (``benchmarks/results/figures/*.png``, at the same relative paths);
- the notebooks, executed, from ``build/notebooks`` (where ``docs/build.py`` and the test
  suite put them). They are plain files with a source folder, not generated ones, because
  mkdocs-jupyter reads a notebook from its source path.
"""

from pathlib import Path

from mkdocs.plugins import event_priority
from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parent.parent
EXECUTED = ROOT / "build" / "notebooks"


@event_priority(100)  # before mkdocs-jupyter's on_files, which turns the notebooks into pages
def on_files(files, config):
    files.append(File.generated(config, "index.md", abs_src_path=str(ROOT / "README.md")))
    for png in sorted((ROOT / "benchmarks" / "results" / "figures").glob("*.png")):
        files.append(File.generated(config, f"benchmarks/results/figures/{png.name}", abs_src_path=str(png)))
    for book in sorted((ROOT / "notebooks").glob("*.ipynb")):
        if not (EXECUTED / book.name).is_file():
            raise FileNotFoundError(f"{EXECUTED / book.name}: run `python docs/build.py` (it executes the notebooks)")
        files.append(File(f"notebooks/{book.name}", src_dir=str(EXECUTED.parent), dest_dir=config["site_dir"],
                          use_directory_urls=config["use_directory_urls"]))
    return files
