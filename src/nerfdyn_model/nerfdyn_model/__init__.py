"""nerfdyn_model: object encoder, compositional NeRF decoder, GNN dynamics, training, model_node."""
