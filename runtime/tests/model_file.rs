//! Model file: exact bytes, every rejection path, sizes.

use runtime::agent::Agent;
use runtime::model::{crc32, write_model, Model, ModelError, HEADER_LEN};
use runtime::spec::{spec_1o_10b, MergeEntry, MsgBits, ObsLayout, QuantScheme, Spec, NO_OBS};
use runtime::testing::build_random_model;

/// A tiny spec: 2 agents, 1 enemy, obs 8, ego 4, 3 actions, 2-byte 4-bit messages.
fn tiny_spec() -> Spec {
    let mut merge = runtime::spec::MergeTable::new();
    for (unit, other, own) in [
        (0u8, 1u16, 0u16),
        (1, 1, 0),
        (2, 0, NO_OBS),
        (2, NO_OBS, NO_OBS),
    ] {
        merge
            .push(MergeEntry {
                unit,
                other_offset: other,
                own_offset: own,
                scale: 0.5,
            })
            .unwrap();
    }
    Spec {
        map: heapless::String::try_from("tiny").unwrap(),
        n_agents: 2,
        n_enemies: 1,
        obs_dim: 8,
        ego_dim: 4,
        n_actions: 3,
        lop_hidden: 4,
        z_lop: 2,
        hidden: 4,
        heads: 1,
        head_dim: 2,
        q_hidden: 4,
        msg_bytes: 2,
        msg_bits: MsgBits::Four,
        quant: QuantScheme::Int8V1,
        msg_clip: heapless::Vec::from_slice(&[1.0, 1.0, 0.5, 2.0]).unwrap(),
        obs_layout: ObsLayout {
            enemy_start: 2,
            enemy_block: 2,
            ally_start: 4,
            ally_block: 2,
            own_start: 6,
            own_block: 2,
        },
        merge,
    }
}

/// Tensor `i` filled with bytes `i, i+1, ...` except where values must be valid: every
/// 4-byte tensor gets small valid numbers.
fn tiny_file() -> Vec<u8> {
    let spec = tiny_spec();
    let mut tensors: Vec<Vec<u8>> = Vec::new();
    runtime::model::for_each_tensor(&spec, |t| {
        let n = t.dims[0] as usize * t.dims[1] as usize;
        let v: Vec<u8> = match t.dtype {
            runtime::model::DType::I8 => (0..n).map(|k| (k as u8).wrapping_mul(7)).collect(),
            runtime::model::DType::I32 => (0..n).flat_map(|k| (k as i32).to_le_bytes()).collect(),
            runtime::model::DType::F32 => (0..n)
                .flat_map(|k| {
                    if k % 2 == 1 && t.dims[1] == 2 {
                        0.0f32
                    } else {
                        0.25f32
                    }
                    .to_le_bytes()
                })
                .collect(),
        };
        tensors.push(v);
    });
    let mut out = vec![0u8; 4096];
    let n = write_model(&spec, |i, _| tensors.get(i).map(|v| v.as_slice()), &mut out).unwrap();
    out.truncate(n);
    out
}

#[test]
fn golden_header_and_spec_bytes() {
    let f = tiny_file();
    // Header: magic, version 1, header_len 32, file_len, spec_offset 32, spec_len, table_offset, count 45, reserved.
    let spec_len = u32::from_le_bytes(f[16..20].try_into().unwrap()) as usize;
    let table = 32 + spec_len.div_ceil(16) * 16;
    let expect_header: Vec<u8> = [
        &b"COPM"[..],
        &1u16.to_le_bytes(),
        &32u16.to_le_bytes(),
        &(f.len() as u32).to_le_bytes(),
        &32u32.to_le_bytes(),
        &(spec_len as u32).to_le_bytes(),
        &(table as u32).to_le_bytes(),
        &45u32.to_le_bytes(),
        &0u32.to_le_bytes(),
    ]
    .concat();
    assert_eq!(&f[..32], &expect_header[..]);
    // The spec section, postcard, field by field (docs/FORMAT.md).
    let spec_bytes: &[u8] = &[
        4, b't', b'i', b'n', b'y', // map: varint length + UTF-8
        2, 1, 8, 4,
        3, // n_agents, n_enemies (u8), obs_dim 8, ego_dim 4 (varint u16), n_actions (u8)
        4, 2, 4, 1, 2,
        4, // lop_hidden, z_lop, hidden (varint), heads (u8), head_dim, q_hidden (varint)
        2, 1, 0, // msg_bytes (u8), msg_bits: Four = variant 1, quant: Int8V1 = variant 0
        4, 0, 0, 0x80, 0x3f, 0, 0, 0x80, 0x3f, 0, 0, 0, 0x3f, 0, 0, 0,
        0x40, // msg_clip: len 4, f32 LE
        2, 2, 4, 2, 6, 2, // obs_layout, 6 varint u16
        4, // merge: len 4, then (unit u8, other varint, own varint, scale f32) each
        0, 1, 0, 0, 0, 0, 0x3f, //
        1, 1, 0, 0, 0, 0, 0x3f, //
        2, 0, 0xff, 0xff, 0x03, 0, 0, 0, 0x3f, //
        2, 0xff, 0xff, 0x03, 0xff, 0xff, 0x03, 0, 0, 0, 0x3f,
    ];
    assert_eq!(&f[32..32 + spec_len], spec_bytes);
    // First table entry: LopEnc1 weight, i8, [4, 8], at the first 16-aligned offset after the table.
    let e = &f[table..table + 16];
    let first = (table + 45 * 16).div_ceil(16) * 16;
    assert_eq!(e[..8], [0, 0, 0, 0, 4, 0, 8, 0]);
    assert_eq!(
        u32::from_le_bytes(e[8..12].try_into().unwrap()) as usize,
        first
    );
    assert_eq!(u32::from_le_bytes(e[12..16].try_into().unwrap()), 32);
    // CRC trailer and a pinned whole-file checksum (changes only with the format).
    let n = f.len();
    assert_eq!(
        u32::from_le_bytes(f[n - 4..].try_into().unwrap()),
        crc32(&f[..n - 4])
    );
    assert_eq!(
        (n, crc32(&f[..n - 4])),
        GOLDEN_LEN_CRC,
        "format changed: update docs/FORMAT.md and bump the version"
    );
    Model::new_checked(&f).unwrap();
}

const GOLDEN_LEN_CRC: (usize, u32) = (1948, 0x0317_ED67);

#[test]
fn truncation_and_extension_are_errors() {
    let f = tiny_file();
    for n in 0..f.len() {
        assert!(
            Model::new_checked(&f[..n]).is_err(),
            "truncated to {n} accepted"
        );
    }
    let mut long = f.clone();
    long.push(0);
    assert!(matches!(
        Model::new_checked(&long),
        Err(ModelError::HeaderLength { .. })
    ));
}

#[test]
fn every_single_bit_flip_is_rejected() {
    let f = tiny_file();
    for i in 0..f.len() {
        for b in 0..8 {
            let mut g = f.clone();
            g[i] ^= 1 << b;
            assert!(
                Model::new_checked(&g).is_err(),
                "flip at byte {i} bit {b} accepted"
            );
        }
    }
}

/// Re-seals a modified body with a correct CRC, so later phases are reached.
fn reseal(f: &mut [u8]) {
    let n = f.len();
    let c = crc32(&f[..n - 4]);
    f[n - 4..].copy_from_slice(&c.to_le_bytes());
}

#[test]
fn inconsistent_files_fail_in_the_named_phase() {
    let f = tiny_file();
    let mut g = f.clone();
    g[0] = b'X';
    assert_eq!(Model::new_checked(&g).unwrap_err(), ModelError::HeaderMagic);
    let mut g = f.clone();
    g[4] = 2;
    assert_eq!(
        Model::new_checked(&g).unwrap_err(),
        ModelError::HeaderVersion(2)
    );
    let mut g = f.clone();
    g[40] ^= 1;
    assert!(matches!(
        Model::new_checked(&g),
        Err(ModelError::Crc { .. })
    ));
    // Spec phase: obs_dim 8 -> 0x7f (over capacity 128? no: 127 fits, use the n_agents byte).
    let mut g = f.clone();
    g[HEADER_LEN + 5] = 40; // n_agents 40 > 16
    reseal(&mut g);
    assert!(matches!(Model::new_checked(&g), Err(ModelError::Spec(_))));
    // Table phase: wrong dims in entry 0.
    let spec_len = u32::from_le_bytes(f[16..20].try_into().unwrap()) as usize;
    let table = 32 + spec_len.div_ceil(16) * 16;
    let mut g = f.clone();
    g[table + 4] = 5;
    reseal(&mut g);
    assert_eq!(
        Model::new_checked(&g).unwrap_err(),
        ModelError::TableEntry { index: 0 }
    );
    // Placement: misaligned offset.
    let mut g = f.clone();
    g[table + 8] += 1;
    reseal(&mut g);
    assert_eq!(
        Model::new_checked(&g).unwrap_err(),
        ModelError::TablePlacement { index: 0 }
    );
    // Value phase: shift 99 in LopEnc1's shift tensor (entry 3).
    let mut g = f.clone();
    let e = table + 3 * 16;
    let off = u32::from_le_bytes(g[e + 8..e + 12].try_into().unwrap()) as usize;
    g[off..off + 4].copy_from_slice(&99i32.to_le_bytes());
    reseal(&mut g);
    assert_eq!(
        Model::new_checked(&g).unwrap_err(),
        ModelError::Value { index: 3 }
    );
    // Errors display.
    assert!(!format!("{}", ModelError::HeaderMagic).is_empty());
    let _: &dyn core::error::Error = &ModelError::HeaderMagic;
}

#[test]
fn sizes_of_the_1o_10b_model() {
    let spec = spec_1o_10b(8, MsgBits::Eight, 2.0);
    let (bytes, _) = build_random_model(&spec, 1);
    let model = Model::new_checked(&bytes).unwrap();
    let agent_size = core::mem::size_of::<Agent>();
    let model_size = core::mem::size_of::<Model>();
    println!(
        "1o_10b: weight bytes {} tensor bytes {} file bytes {} MACs/step {} init MACs {} size_of Agent {} size_of Model {}",
        spec.weight_bytes(),
        model.tensor_bytes(),
        bytes.len(),
        spec.macs_per_step(),
        spec.macs_init(),
        agent_size,
        model_size
    );
    assert_eq!(spec.weight_bytes(), 63_296);
    assert!(spec.weight_bytes() <= 64 * 1024);
    assert_eq!(spec.macs_per_step(), 64_000);
    assert_eq!(
        agent_size, AGENT_SIZE_64BIT,
        "documented in docs/RUNTIME.md"
    );
    assert!(agent_size <= 8 * 1024);
    // The same network under Int8V2 (the default export): the f32 last Q layer adds 3 bytes per
    // weight (7 x 64), still within 64 KiB; two tensors fewer.
    let v2 = runtime::spec::Spec {
        quant: runtime::spec::QuantScheme::Int8V2,
        ..spec
    };
    let (bytes_v2, _) = build_random_model(&v2, 1);
    let model_v2 = Model::new_checked(&bytes_v2).unwrap();
    println!(
        "1o_10b Int8V2: weight bytes {} tensor bytes {} file bytes {} i16 scratch {}",
        v2.weight_bytes(),
        model_v2.tensor_bytes(),
        bytes_v2.len(),
        runtime::agent::ScratchSizes::of(&v2).i16s
    );
    assert_eq!(v2.weight_bytes(), 63_296 + 3 * 7 * 64);
    assert!(v2.weight_bytes() <= 64 * 1024);
    assert_eq!(model_v2.tensors().count(), runtime::model::TENSOR_COUNT_V2);
    // Int8V3: the same tensors and weights; the LOP points move from the i8 arena to the
    // i16 one (2 obs + 2 lop_hidden elements).
    let v3 = runtime::spec::Spec {
        quant: runtime::spec::QuantScheme::Int8V3,
        ..v2.clone()
    };
    let (bytes_v3, _) = build_random_model(&v3, 1);
    let model_v3 = Model::new_checked(&bytes_v3).unwrap();
    let (s2, s3) = (
        runtime::agent::ScratchSizes::of(&v2),
        runtime::agent::ScratchSizes::of(&v3),
    );
    println!(
        "1o_10b Int8V3: tensor bytes {} file bytes {} i8 scratch {} (Int8V2 {}) i16 scratch {} (Int8V2 {})",
        model_v3.tensor_bytes(),
        bytes_v3.len(),
        s3.i8s,
        s2.i8s,
        s3.i16s,
        s2.i16s
    );
    assert_eq!(v3.weight_bytes(), v2.weight_bytes());
    assert_eq!(model_v3.tensor_bytes(), model_v2.tensor_bytes());
    let lop = 2 * (v3.obs_dim as usize + v3.lop_hidden as usize);
    assert_eq!(s3.i16s, s2.i16s + lop);
    assert_eq!(s3.i8s + lop, s2.i8s);
    assert_eq!(s3.f32s, s2.f32s);
}

#[cfg(target_pointer_width = "64")]
const AGENT_SIZE_64BIT: usize = 7552;
#[cfg(not(target_pointer_width = "64"))]
const AGENT_SIZE_64BIT: usize = core::mem::size_of::<Agent>();

/// An agent sized to the 1o_10b model (`ScratchSizes::of` its spec, what codegen emits as
/// `CopAgent`) steps exactly like the maximum-capacity one and is smaller; one arena entry
/// short is refused with the sizes named.
#[test]
fn an_agent_sized_to_the_model_steps_like_the_full_one() {
    use runtime::agent::{AgentError, ScratchSizes};
    let spec = spec_1o_10b(8, MsgBits::Eight, 2.0);
    let (bytes, _) = build_random_model(&spec, 4);
    let model = Model::new_checked(&bytes).unwrap();
    let need = ScratchSizes::of(model.spec());
    assert_eq!(
        need,
        ScratchSizes {
            f32s: 655,
            i8s: 623,
            i16s: 0
        }
    );
    let s0: Vec<f32> = (0..spec.ego_dim).map(|i| (i % 7) as f32 / 7.0).collect();
    let obs: Vec<f32> = (0..spec.obs_dim)
        .map(|i| (i % 5) as f32 / 5.0 - 0.4)
        .collect();
    let avail = [true; 7];
    let mut full = Agent::new(&model, 2, &s0).unwrap();
    let mut sized = Agent::<655, 623>::new_sized(&model, 2, &s0).unwrap();
    let mut inbox: Vec<runtime::agent::Received> = Vec::new();
    for t in 0..6 {
        let a = full.step(&obs, &avail, &inbox).unwrap();
        let b = sized.step(&obs, &avail, &inbox).unwrap();
        assert_eq!((a.action, &a.payload), (b.action, &b.payload), "step {t}");
        assert_eq!(full.q_values(), sized.q_values());
        assert_eq!(full.cop().values(), sized.cop().values());
        inbox = vec![runtime::agent::Received {
            sender: 5,
            age: 1,
            payload: a.payload.clone(),
        }];
    }
    let small = core::mem::size_of::<Agent<'static, 'static, 655, 623>>();
    assert!(small + 1800 < core::mem::size_of::<Agent>(), "{small}");
    let want = AgentError::Scratch {
        have_f32: 654,
        have_i8: 623,
        have_i16: runtime::agent::MAX_I16_SCRATCH,
        need_f32: 655,
        need_i8: 623,
        need_i16: 0,
    };
    assert_eq!(
        Agent::<654, 623>::new_sized(&model, 2, &s0).err(),
        Some(want)
    );
    let mut blank = Agent::<655, 622>::blank_sized(&model);
    assert!(matches!(
        blank.start(0, &s0),
        Err(AgentError::Scratch { .. })
    ));
    assert!(matches!(
        blank.step(&obs, &avail, &[]),
        Err(AgentError::Scratch { .. })
    ));
}
