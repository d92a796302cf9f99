# Evaluation protocol (SPEC section 5; evaluation.metrics.MotionNetMetrics), read by both apps:
# the cells dropped on each side of the grid before scoring.
border: 8
