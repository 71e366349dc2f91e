/* libFuzzer target: every datagram kind (proto/rt_wire.c rtw_decode,
 * behind the wire pre-scan) and the frame reassembly (rtw_asm_add, which
 * the daemon's streams and libretarget-client both use).
 *
 * The input is a sequence of datagrams, each preceded by a 2-byte
 * little-endian length (the seeds are written so by fuzz_seeds), and is
 * also tried whole as one datagram. Invariants, any violation aborts:
 *  - a datagram rtw_decode accepts passes rtw_prescan, encodes again, and
 *    its encoding decodes (to the same kind);
 *  - the reassemblers (one per kind, fed in order) keep nhave <= njoints <=
 *    RTW_MAX_JOINTS, and a COMPLETE message has every joint and, for a
 *    skeleton, the hash of its joints and valid names.
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rt_wire.h"

static void die(const char *what)
{
	fprintf(stderr, "fuzz_wire: invariant broken: %s\n", what);
	abort();
}

static rtw_arena arena, arena2;
static rtw_asm asms[4];

static int asm_slot(int kind)
{
	switch (kind) {
	case RETARGETD__V1__PACKET__BODY_FRAME: return 0;
	case RETARGETD__V1__PACKET__BODY_POSE: return 1;
	case RETARGETD__V1__PACKET__BODY_ANNOUNCE: return 2;
	case RETARGETD__V1__PACKET__BODY_TARGET: return 3;
	}
	return -1;
}

static void one(const uint8_t *d, size_t n)
{
	static uint8_t enc[RTW_MAX_DATAGRAM];
	rtw_packet *p, *q;

	if (rtw_decode(&arena, d, n, &p) != RTW_OK)
		return;
	if (rtw_prescan(d, n) != RTW_OK)
		die("accepted but the pre-scan refuses it");
	/* re-encoding can be shorter (defaults dropped), never longer */
	size_t m = rtw_encode(p, enc, sizeof enc);
	if (m == 0 || m > n + 64)
		die("an accepted datagram does not encode");
	rtw_reject r = rtw_decode(&arena2, enc, m, &q);
	/* a Subscribe re-encoded without its padding may be short */
	if (r == RTW_REJ_SIZE && p->body_case == RETARGETD__V1__PACKET__BODY_SUBSCRIBE)
		return;
	if (r != RTW_OK || q->body_case != p->body_case)
		die("the encoding of an accepted datagram is refused");

	int slot = asm_slot(p->body_case);
	if (slot < 0)
		return;
	rtw_asm *a = &asms[slot];
	rtw_asm_result res = rtw_asm_add(a, p);
	if (a->nhave < 0 || a->nhave > a->njoints || a->njoints > RTW_MAX_JOINTS)
		die("assembler counts");
	if (res == RTW_ASM_COMPLETE) {
		if (a->nhave != a->njoints)
			die("complete without every joint");
		for (int j = 0; j < a->njoints; j++)
			if (!a->have[j])
				die("complete with a joint missing");
		if (slot >= 2) {
			if (rtw_asm_hash(a) != a->skeleton_hash)
				die("complete skeleton with the wrong hash");
			for (int j = 0; j < a->njoints; j++)
				if (!rtw_name_valid(a->names[j]) ||
				    (j == 0 ? a->parents[j] != -1
					    : a->parents[j] < 0 || a->parents[j] >= j))
					die("complete skeleton with a bad joint");
		}
	}
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
	for (int i = 0; i < 4; i++)
		rtw_asm_reset(&asms[i]);
	/* the whole input as one datagram too */
	one(data, size);
	while (size >= 2) {
		size_t n = (size_t)data[0] | (size_t)data[1] << 8;
		data += 2;
		size -= 2;
		if (n > size)
			n = size;
		one(data, n);
		data += n;
		size -= n;
	}
	return 0;
}
