"""PyTorch reference of the BEVDilation tiny/nuScenes model (docs/model.md), trainable, with the official
state_dict keys. Entry point: `tools.torch_ref.model.BEVDilation`."""
