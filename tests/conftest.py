import os

# Fixed thread counts: the suite must give the same numbers on every run.
os.environ.setdefault("OMP_NUM_THREADS", "1")
import torch  # noqa: E402

torch.set_num_threads(1)
