"""Running an exported file: an onnxruntime session and OnnxPredictor, which groups a batch as eager GRANP does."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

from granp.serving.onnx_schema import INPUTS


def session(path, threads: int = 1):
    """An onnxruntime CPU session for an exported file: every graph optimisation, `threads` intra-op threads
    (match PyTorch's), operators run one after another (the graph has little to run side by side)."""
    import onnxruntime

    options = onnxruntime.SessionOptions()
    options.graph_optimization_level = onnxruntime.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.execution_mode = onnxruntime.ExecutionMode.ORT_SEQUENTIAL
    options.intra_op_num_threads, options.inter_op_num_threads = threads, 1
    return onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


class OnnxPredictor:
    """Runs an exported file on a prepared batch grouped as eager GRANP groups its GAT: targets sorted by
    neighbour count in groups (as many as RecurrentGraphEmbedding makes, and one per thread where each gets
    SIDE_BY_SIDE_MIN targets), one onnxruntime call per group with
    the neighbour slots cut to the group's own largest count and, with scene context, only the group's scenes
    and their used window slots (or, where a cost estimate says it is cheaper, whole scenes in SCENE_GROUPS
    groups: a scene split over groups has its windows encoded in each); the outputs are put back in the batch's order (each target's prediction does
    not depend on the other targets of the call, so the grouping changes only the time). Why: the traced graph
    cannot group (the counts are data), and one call pads every target's graph to the batch's slots (GAT cost
    V^2). `predictor(batch)` -> the file's outputs by name as numpy arrays over the batch's targets: {"mean_m",
    "sigma_m", "rho"}, or for a mixture {"weights", "mean_m", "sigma_m", "rho"} per component
    (granp.serving.onnx_schema)."""

    def __init__(self, path, threads: int = 1):
        # Threads go to running groups side by side (one intra-op thread each, onnxruntime releases the GIL):
        # measured faster than splitting each group's small operators over the threads.
        self.session, self.threads = session(path, 1), threads
        self.names = [i.name for i in self.session.get_inputs()]
        self.outputs = [o.name for o in self.session.get_outputs()]
        # The calls run on the predictor's own threads (one pool for its life), which flush denormals: the
        # GAT's tiny edge weights and masked logits underflow exp, and onnxruntime's CPU kernels take several
        # times longer on denormal numbers (measured: the GAT softmax 3.2x; its own set_denormal_as_zero option
        # changed nothing in the released CPU build). The caller's thread is left as it is.
        self.pool = ThreadPoolExecutor(threads, initializer=_flush_denormals)

    def __call__(self, batch: dict) -> dict:
        import numpy as np

        from granp.models.embedding import GAT_GROUP_MIN, GAT_GROUPS

        feed = {n: np.asarray(batch[n]) for n in self.names}
        counts = feed["nbr_mask"].sum(1)
        # As many groups as the eager GAT makes, and at least one per thread where each holds SIDE_BY_SIDE_MIN
        # targets: a dense scene then runs on every thread (its windows encoded in each group).
        groups = max(
            1, min(GAT_GROUPS, len(counts) // GAT_GROUP_MIN), min(self.threads, len(counts) // self.SIDE_BY_SIDE_MIN)
        )
        split = np.array_split(np.argsort(counts, kind="stable"), groups)
        if "scene" in feed and groups > 1:  # a scene split over groups has its windows encoded in each
            by_scene = self._scene_groups(counts, feed["scene"], len(feed["ctx_mask"]), self.SCENE_GROUPS)
            windows = feed["ctx_mask"].sum(1)
            split = min(split, by_scene, key=lambda s: self._cost(s, counts, feed["scene"], windows))
        # Widest (dearest) group first, for balance when groups run side by side.
        parts = list(self.pool.map(lambda group: self._run(feed, group), split[::-1]))[::-1]
        out = {}
        for k, name in enumerate(self.outputs):
            out[name] = np.empty((len(counts), *parts[0][k].shape[1:]), parts[0][k].dtype)
            for group, part in zip(split, parts):
                out[name][group] = part[k]
        return out

    # Relative cost of a group (fitted to OnnxPredictor's times over both ways of grouping, 128 and 512
    # targets of the test set of tests/conftest.py, shipped checkpoint, this 2-core CPU): per target and
    # squared node count of the group, per window encoded, per target and window slot of the group.
    COST = {"node2": 0.68, "window": 1.94, "slot": 1.23}
    SCENE_GROUPS = 6
    # Targets per group at least for a batch to be split over the threads (one scene of 144 windows, shipped
    # checkpoint's size, 2 threads: 8 targets take as long split as not, 12 are 11 % faster split, 30 are 27 %).
    SIDE_BY_SIDE_MIN = 6

    @staticmethod
    def _scene_groups(counts, scene, scenes: int, k: int) -> list:
        """Whole scenes sorted by their largest neighbour count, in about k groups of equal targets."""
        import numpy as np

        top = np.zeros(scenes, counts.dtype)
        np.maximum.at(top, scene, counts)
        order = np.lexsort((scene, top[scene]))
        ends = np.flatnonzero(np.diff(np.r_[scene[order], -1]) != 0) + 1  # where each scene's targets end
        at = np.minimum(np.searchsorted(ends, np.arange(1, k) * len(counts) / k), len(ends) - 1)
        cuts = np.unique(ends[at])
        return np.split(order, cuts[cuts < len(counts)])

    def _cost(self, split: list, counts, scene, windows) -> float:
        """The estimated time of `split` on the predictor's threads: the groups' summed cost spread over them,
        or the dearest group where it alone takes longer (one thread: the sum)."""
        import numpy as np

        costs = []
        for group in split:
            used = windows[np.unique(scene[group])]
            v = int(counts[group].max()) + 1
            cost = self.COST["node2"] * len(group) * v * v + self.COST["window"] * used.sum()
            costs.append(cost + self.COST["slot"] * len(group) * used.max())
        return max(sum(costs) / self.threads, max(costs))

    def _run(self, feed: dict, group):
        import numpy as np

        n = max(1, int(feed["nbr_mask"][group].sum(1).max()))  # the file's neighbour dimension is at least 1
        cut = {}
        for name, value in feed.items():
            shape = INPUTS[name][0]
            if shape[0] == "B":
                value = value[group]
            if "N" in shape:
                value = value[(slice(None),) * shape.index("N") + (slice(0, n),)]
            if "N+1" in shape:
                value = value[..., : n + 1, : n + 1]
            cut[name] = value
        if "scene" in cut:  # only the group's scenes and their used slots: the file encodes every scene it is given
            used, inverse = np.unique(cut["scene"], return_inverse=True)
            cut["scene"] = inverse.astype(np.int64)
            m = max(1, int(feed["ctx_mask"][used].sum(1).max()))
            for name in cut:
                if INPUTS[name][0][0] == "S":
                    cut[name] = feed[name][used, :m]
        return self.session.run(None, cut)


def _flush_denormals() -> None:
    import torch

    torch.set_flush_denormal(True)  # sets this thread's SSE/NEON control register: tiny values become 0
