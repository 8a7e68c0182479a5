"""Transfer methods, one module each, behind the protocol in ``base``. Adding a method = adding a file
and a line here."""
from ebtl_core.methods.aa import ActionAdvising
from ebtl_core.methods.base import Method, StepContext, Teacher, linear_decay
from ebtl_core.methods.ebtl import EBTL
from ebtl_core.methods.finetune import FineTune
from ebtl_core.methods.jsrl import JumpStart
from ebtl_core.methods.ksrl import Kickstarting

METHODS: dict[str, type[Method]] = {m.name: m for m in (Method, ActionAdvising, FineTune, Kickstarting, JumpStart, EBTL)}

__all__ = ["METHODS", "Method", "StepContext", "Teacher", "linear_decay", "EBTL", "ActionAdvising",
           "FineTune", "Kickstarting", "JumpStart"]
