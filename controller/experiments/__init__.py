"""The seed paper's two experiments ("Robot experiment": drinking water through a straw, pouring water) end to end
on the simulated arm: scenes, a simulated teacher, the learn -> plan -> replay pipeline, scoring and the report.
`wmra demo` (controller/commands/demo.py) runs them."""
