"""``python -m labstand.cli`` is ``labstand``."""

from labstand.cli import entry

# The guard matters: Dask's LocalCluster starts its workers by spawning fresh interpreters that import
# the main module again (as __mp_main__); unguarded, each would run the command line once more.
if __name__ == "__main__":
    entry()
