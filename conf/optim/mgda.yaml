# MGDA-UB on single clips, official settings (SPEC section 4): Adam 0.002, x0.5 at epochs
# 20, 40, 50, 65, classification weight 2.0 (optim=mgda_pairs: milestones 20, 40, 50, 60).
# The official 70 epochs live in the trainer group: add `trainer.max_epochs=70` (the
# paper_table1 rows do).
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 0.002
scheduler:
  _target_: motionnet_pl.optim.schedule.multistep_lr
  _partial_: true
  milestones: [20, 40, 50, 65]
  gamma: 0.5
  timing: lightning
mgda:
  _target_: motionnet_pl.optim.mgda.MGDA
  normalization: none          # none | l2 | loss | loss+
  # Added with their plain weights, outside the balancing, as in the authors' release;
  # put a term into a balanced task with e.g. loss.terms.spatial.task=motion.
  fixed_tasks: [spatial, fg_temporal, bg_temporal]
  task_weights:
    cls: 2.0
  max_iter: 250
  tol: 1.0e-06
  grad_scale: 1.0              # e.g. 1024 under 16-bit precision (the scales do not change)
