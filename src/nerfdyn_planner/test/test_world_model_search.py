"""LS-RRT on the shipped world model in a simulated four-box scene: the search's fast paths grow the tree the
plain path grows."""

from __future__ import annotations

import numpy as np
import torch


def test_the_memo_and_the_sparse_gnn_grow_the_plain_paths_tree():
    """The memo of predicted objects' grids (``WorldModel.node_memo``) serves repeats instead of decoding them
    again, and at inference the GNN computes only the edges into the nodes it updates
    (``PropagationNetwork.sparse_inference``): on a fixed seed the search's tree, its path and the predicted
    centers along it are those of the plain path (bit for bit without the memo; to float rounding without
    the sparse GNN), with fewer objects decoded."""
    from nerfdyn_model.world_model import WorldModel
    from nerfdyn_perception.masks import Masker, load_object_table
    from nerfdyn_planner.plan_benchmark import observation_from_cell
    from nerfdyn_planner.rrt import LatentRRT, RRTConfig
    from nerfdyn_planner.tasks import random_task
    from nerfdyn_sim.cameras import RigConfig
    from nerfdyn_sim.cell import CellConfig, PushingCell

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    base = WorldModel.load()
    try:
        masker = Masker(load_object_table())
        task = random_task(4, 5)
        with PushingCell(CellConfig(), RigConfig()) as cell:
            cell.build(task.to_scene())
            obs = observation_from_cell(cell, masker, 0)
        results, decoded = [], []
        for memo, sparse in ((True, True), (False, True), (False, False)):
            base.dyn.sparse_inference = sparse
            wm = WorldModel(base.ae, base.dyn, node_memo=memo)
            root = wm.encode_observation(obs)
            cfg = RRTConfig(max_samples=150, max_seconds=600.0, seed=3)
            results.append(LatentRRT(wm, task, masker.table.names, cfg).plan(root))
            decoded.append(wm.decoded_objects)
    finally:
        torch.set_num_threads(threads)
        base.dyn.sparse_inference = True
    fast, no_memo, plain = results
    assert fast.tree_size == no_memo.tree_size == plain.tree_size and fast.expansions == plain.expansions
    assert np.array_equal(fast.actions, no_memo.actions) and np.array_equal(fast.com_path, no_memo.com_path)
    assert np.allclose(no_memo.actions, plain.actions, atol=1e-6) and np.allclose(no_memo.com_path, plain.com_path,
                                                                                 atol=1e-5)
    assert decoded[0] < 0.9 * decoded[1] and decoded[1] == decoded[2]
