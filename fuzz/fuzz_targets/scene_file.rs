//! Scene files: arbitrary bytes must parse or fail with an error, never panic;
//! a scene that parses must survive a JSON round trip and geometry queries.
#![no_main]

use libfuzzer_sys::fuzz_target;
use tfgrasp::sim::scene::Scene;

fuzz_target!(|data: &[u8]| {
    if let Ok(scene) = Scene::from_json_bytes(data) {
        let again = Scene::from_json(&scene.to_json()).expect("a valid scene re-parses");
        assert_eq!(again.objects.len(), scene.objects.len());
        for g in scene.geometry() {
            let _ = g.spans([0.0, 0.0, 0.05], [1.0, 0.3, 0.0]);
            let _ = g.contains([0.4, 0.0, 0.02]);
        }
    }
});
