"""LS-RRT on the shipped world model in a simulated four-box scene: the search's fast paths grow the tree the
plain path grows."""

from __future__ import annotations

import numpy as np
import torch

from nerfdyn_planner.rrt import LatentRRT, RRTConfig
from nerfdyn_planner.tasks import random_task


def test_the_node_memo_grows_the_same_tree_with_fewer_decodes():
    """The memo of predicted objects' grids (``WorldModel.node_memo``) serves repeats instead of decoding
    them again: on a fixed seed the search's tree, its path and the predicted centers along it are bit for
    bit those of decoding every object, with fewer objects decoded."""
    from nerfdyn_model.world_model import WorldModel
    from nerfdyn_perception.masks import Masker, load_object_table
    from nerfdyn_planner.plan_benchmark import observation_from_cell
    from nerfdyn_sim.cameras import RigConfig
    from nerfdyn_sim.cell import CellConfig, PushingCell

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        masker = Masker(load_object_table())
        task = random_task(4, 5)
        with PushingCell(CellConfig(), RigConfig()) as cell:
            cell.build(task.to_scene())
            obs = observation_from_cell(cell, masker, 0)
        base = WorldModel.load()
        results, decoded = [], []
        for memo in (True, False):
            wm = WorldModel(base.ae, base.dyn, node_memo=memo)
            root = wm.encode_observation(obs)
            cfg = RRTConfig(max_samples=150, max_seconds=600.0, seed=3)
            results.append(LatentRRT(wm, task, masker.table.names, cfg).plan(root))
            decoded.append(wm.decoded_objects)
    finally:
        torch.set_num_threads(threads)
    fast, plain = results
    assert fast.tree_size == plain.tree_size and fast.expansions == plain.expansions
    assert np.array_equal(fast.actions, plain.actions) and np.array_equal(fast.com_path, plain.com_path)
    assert decoded[0] < 0.9 * decoded[1]
