"""Where the shipped data lives: models (package ``drake_us``) and station descriptions."""

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
MODELS_DIR = REPO_ROOT / "models"
SYSTEMS_DIR = REPO_ROOT / "systems"
DEFAULT_SCENARIO_FILE = SYSTEMS_DIR / "scan_station.scenarios.yaml"


def AddDrakeUsPackage(package_map) -> None:
    """Registers ``package://drake_us/...`` (models/package.xml) in a pydrake PackageMap."""
    if not package_map.Contains("drake_us"):
        package_map.AddPackageXml(str(MODELS_DIR / "package.xml"))


def CacheDir() -> Path:
    """Where built data is kept between runs (volunteer atlases): ``$DRAKE_US_CACHE``, else
    ``$XDG_CACHE_HOME/drake_us``, else ``~/.cache/drake_us``."""
    import os

    if os.environ.get("DRAKE_US_CACHE"):
        return Path(os.environ["DRAKE_US_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "drake_us"
