"""Turn test_vectors.json into a C header for the C unit tests (stdlib only; run by make)."""
import json
import sys

ERRORS = {"overflow": -1, "cobs": -2, "short": -3, "crc": -4, "version": -5}


def arr(hexstr: str) -> str:
    data = bytes.fromhex(hexstr)
    return "{" + ",".join(str(b) for b in data) + "}" if data else "{0}", len(data)


def main(src: str, dst: str) -> None:
    doc = json.load(open(src))
    out = ["/* generated from test_vectors.json by tools/vectors_to_c.py: do not edit */",
           "typedef struct { const char *name; long value; } tv_field_t;",
           "typedef struct { const char *name; int type, seq; const uint8_t *payload; size_t payload_len;",
           "  const uint8_t *wire; size_t wire_len; const char *message; const tv_field_t *fields; size_t n_fields; } tv_frame_t;",
           "typedef struct { int result, type, seq, frame_index; } tv_event_t;",
           "typedef struct { const char *name; const uint8_t *wire; size_t wire_len; const tv_event_t *events; size_t n_events; } tv_stream_t;",
           "typedef struct { const uint8_t *data; size_t len; unsigned crc; } tv_crc_t;",
           "typedef struct { const uint8_t *dec; size_t dec_len; const uint8_t *enc; size_t enc_len; } tv_cobs_t;",
           f"#define TV_PROTOCOL_VERSION {doc['protocol_version']}"]
    crc_rows, cobs_rows, frame_rows, stream_rows = [], [], [], []
    for i, v in enumerate(doc["crc16"]):
        a, n = arr(v["data_hex"])
        out.append(f"static const uint8_t tv_crc_{i}[] = {a};")
        crc_rows.append(f"{{tv_crc_{i}, {n}, {v['crc']}u}}")
    for i, v in enumerate(doc["cobs"]):
        a, n = arr(v["decoded_hex"])
        b, m = arr(v["encoded_hex"])
        out.append(f"static const uint8_t tv_cobs_d{i}[] = {a};")
        out.append(f"static const uint8_t tv_cobs_e{i}[] = {b};")
        cobs_rows.append(f"{{tv_cobs_d{i}, {n}, tv_cobs_e{i}, {m}}}")
    for i, v in enumerate(doc["frames"]):
        a, n = arr(v["payload_hex"])
        b, m = arr(v["wire_hex"])
        out.append(f"static const uint8_t tv_fp{i}[] = {a};")
        out.append(f"static const uint8_t tv_fw{i}[] = {b};")
        fl = [f'{{"{k}", {int(x)}L}}' for k, x in v["fields"].items() if isinstance(x, int)]
        out.append(f"static const tv_field_t tv_ff{i}[] = {{{', '.join(fl) or '{0, 0}'}}};")
        frame_rows.append(f'{{"{v["name"]}", {v["type"]}, {v["seq"]}, tv_fp{i}, {n}, tv_fw{i}, {m}, '
                          f'"{v["message"]}", tv_ff{i}, {len(fl)}}}')
    for i, v in enumerate(doc["streams"]):
        b, m = arr(v["wire_hex"])
        out.append(f"static const uint8_t tv_sw{i}[] = {b};")
        evs = []
        for e in v["events"]:
            if isinstance(e, int):
                evs.append(f"{{1, 0, 0, {e}}}")
            else:
                kind, *rest = e.split(":")
                t, s = (int(rest[0]), int(rest[1])) if rest else (0, 0)
                evs.append(f"{{{ERRORS[kind]}, {t}, {s}, -1}}")
        out.append(f"static const tv_event_t tv_se{i}[] = {{{', '.join(evs) or '{0, 0, 0, 0}'}}};")
        stream_rows.append(f'{{"{v["name"]}", tv_sw{i}, {m}, tv_se{i}, {len(evs)}}}')
    out.append(f"static const tv_crc_t tv_crcs[] = {{{', '.join(crc_rows)}}};")
    out.append(f"static const tv_cobs_t tv_cobs[] = {{{', '.join(cobs_rows)}}};")
    out.append(f"static const tv_frame_t tv_frames[] = {{{', '.join(frame_rows)}}};")
    out.append(f"static const tv_stream_t tv_streams[] = {{{', '.join(stream_rows)}}};")
    open(dst, "w").write("\n".join(out) + "\n")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
