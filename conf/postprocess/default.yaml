# Jitter suppression at inference (SPEC section 3; models.postprocess.suppress_jitter), read by
# both apps: the motion of a cell is zeroed at every step when its class is background
# (use_class), its motion state is static (use_state) or its 1 s displacement is at most
# min_norm metres (null: no such rule).
use_class: true
use_state: true
min_norm: 0.2
