"""tools/probe_fallback_variants.py with the fallback tracker's heading_coupling set (argv[1]), the rest its own args."""
import dataclasses, sys
sys.path.insert(0, "tools")
import advo.pipeline.stages.run as run
k = float(sys.argv.pop(1))
run.FALLBACK_CLASSICAL = dataclasses.replace(run.FALLBACK_CLASSICAL, heading_coupling=k)
import probe_fallback_variants
sys.exit(probe_fallback_variants.main(sys.argv[1:]))
