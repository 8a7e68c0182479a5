# The Locked Room teacher trained with the energy loss, margins (10, 15).
extends: teacher.yaml
name: locked_room-teacher-energy
energy:
  regularize: true
  weight: 0.1
