use caql::backend::gpu::{ALL_KERNELS, Access};
use caql::kernels::layout::{KeyEntry, Params, Pred};

fn module(spec: &caql::backend::gpu::KernelSpec) -> (naga::Module, naga::valid::ModuleInfo) {
    let src = spec.wgsl();
    let m = naga::front::wgsl::parse_str(&src).unwrap_or_else(|e| {
        panic!("{}: {}", spec.name, e.emit_to_string(&src));
    });
    let info = naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::empty(),
    )
    .validate(&m)
    .unwrap_or_else(|e| panic!("{}: {}", spec.name, e.emit_to_string(&src)));
    (m, info)
}

#[test]
fn every_kernel_validates_and_its_bindings_match_the_rust_table() {
    for spec in ALL_KERNELS {
        let (m, _) = module(spec);
        let mut seen = vec![false; spec.bindings.len()];
        for (_, g) in m.global_variables.iter() {
            let Some(rb) = &g.binding else { continue };
            assert_eq!(rb.group, 0, "{}: group", spec.name);
            let i = rb.binding as usize;
            assert!(
                i < spec.bindings.len(),
                "{}: binding {i} not in the table",
                spec.name
            );
            let access = match g.space {
                naga::AddressSpace::Uniform => Access::Uniform,
                naga::AddressSpace::Storage { access } => {
                    if access.contains(naga::StorageAccess::STORE) {
                        Access::ReadWrite
                    } else {
                        Access::Read
                    }
                }
                other => panic!("{}: binding {i} in {other:?}", spec.name),
            };
            assert_eq!(
                access, spec.bindings[i],
                "{}: binding {i} ({:?})",
                spec.name, g.name
            );
            seen[i] = true;
        }
        assert!(
            seen.iter().all(|&s| s),
            "{}: table has bindings the shader lacks",
            spec.name
        );
        for ep in spec.entry_points {
            assert!(
                m.entry_points.iter().any(|e| e.name == *ep),
                "{}: no entry point {ep}",
                spec.name
            );
        }
    }
}

#[test]
fn wgsl_structs_have_the_size_of_their_rust_mirrors() {
    let (m, _) = module(&caql::backend::gpu::BELIEF_PREDICT);
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(m.to_ctx()).unwrap();
    let size_of = |name: &str| {
        let (h, _) = m
            .types
            .iter()
            .find(|(_, t)| t.name.as_deref() == Some(name))
            .unwrap_or_else(|| panic!("no WGSL struct {name}"));
        layouter[h].size as usize
    };
    assert_eq!(size_of("Params"), std::mem::size_of::<Params>());
    assert_eq!(size_of("Pred"), std::mem::size_of::<Pred>());
    assert_eq!(size_of("KeyEntry"), std::mem::size_of::<KeyEntry>());
    // Field offsets of Params, in declaration order.
    let (h, _) = m
        .types
        .iter()
        .find(|(_, t)| t.name.as_deref() == Some("Params"))
        .unwrap();
    let naga::TypeInner::Struct { members, .. } = &m.types[h].inner else {
        panic!("Params is a struct")
    };
    assert_eq!(members.len(), std::mem::size_of::<Params>() / 4);
    for (i, mem) in members.iter().enumerate() {
        assert_eq!(mem.offset as usize, 4 * i, "Params.{:?}", mem.name);
    }
}
