"""HTTP routers, one per domain: grasp, health, model, metrics (and the demo page/visualize)."""
