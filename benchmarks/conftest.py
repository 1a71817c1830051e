import os

os.environ.setdefault("CORL_BENCH_THREADS", "1")


def pytest_configure(config):
    import tempfile

    root = tempfile.mkdtemp(prefix="corl-bench-bench-")
    os.environ.setdefault("MINARI_DATASETS_PATH", os.path.join(root, "minari"))
