"""mkdocs hooks: the README is the site's front page (one text, not a copy), its links to docs/ pages
taken from inside docs/; the API pages read the sources as the installed package ``asmc_cosim`` (the
repository keeps fmus/ and orchestrator/ at its top, pyproject.toml maps them), through a folder of two
links that mkdocstrings reads (``paths`` in mkdocs.yml)."""
import os
from pathlib import Path

from mkdocs.plugins import event_priority
from mkdocs.structure.files import File

#: Where the package is laid out for mkdocstrings, relative to mkdocs.yml (its ``paths`` option).
API_SOURCES = Path("build") / "api-sources"


@event_priority(100)  # before mkdocstrings reads its paths (it keeps only folders that exist)
def on_config(config):
    root = Path(config.config_file_path).parent
    package = root / API_SOURCES / "asmc_cosim"
    package.mkdir(parents=True, exist_ok=True)
    for name in ("fmus", "orchestrator"):
        link = package / name
        if not link.is_symlink():
            os.symlink(root / name, link, target_is_directory=True)
    return config


def on_files(files, config):
    readme = Path(config.config_file_path).parent / "README.md"
    text = readme.read_text().replace("](docs/", "](")
    files.append(File.generated(config, "index.md", content=text))
    return files
