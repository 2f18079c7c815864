"""The robot side of Robo-ABC: affordance query, dense correspondence, grasp
selection, the PyBullet Franka scene and the HTTP API. Imports stay light here;
each subpackage loads its heavy dependencies when used."""

from abc_memory.config import register_stage

# The config tables of this layer (see abc_memory.config): `[query]`, `[grasp]`, ... in a config file.
register_stage("query", "runtime.query:QueryConfig", method=True)
register_stage("correspondence", "runtime.correspondence.default:DefaultConfig", method=True)
register_stage("dift", "runtime.correspondence.dift:DiftConfig", method=True)
register_stage("eval", "runtime.eval.evaluate:EvalConfig")
register_stage("grasp", "runtime.grasp.pipeline:PipelineConfig")
register_stage("serve", "runtime.api.config:ApiConfig")
