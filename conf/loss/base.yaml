# Base terms of SPEC section 4; each term is one object (name, weight, __call__(outputs, batch)).
terms:
  cls:
    _target_: motionnet_pl.losses.terms.ClassificationLoss
    weight: 1.0
    class_weights: [0.005, 1.0, 1.0, 1.0, 1.0]
  state:
    _target_: motionnet_pl.losses.terms.StateLoss
    weight: 1.0
    state_weights: [0.005, 1.0]
  motion:
    _target_: motionnet_pl.losses.terms.MotionLoss
    weight: 1.0
    class_weights: [0.005, 1.0, 1.0, 1.0, 1.0]
