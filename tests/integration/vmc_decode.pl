#!/usr/bin/perl
# An independent VMC Marionette for the tests: OSC decoded by Protocol::OSC
# (Debian libprotocol-osc-perl, a Perl implementation: not liblo, not ours).
# It receives bundles on 127.0.0.1:PORT until TIMEOUT seconds pass without
# one, rebuilds each bundle's world joint positions from the bones (Unity's
# humanoid hierarchy, local position and rotation under the parent, the
# root's transform on top), and compares them with the poses retargetd
# published on its own protocol (retarget-sub --jsonl), bundle i against
# pose i, converted to Unity's axes (MIRROR: x or z, the axis a right-handed
# Y-up avatar loses on import: z for VRM 0.x, x for VRM 1.0). The bones'
# local positions are compared with the target's rest offsets (TARGET.bvh,
# the target skeleton in metres).
#   vmc_decode.pl PORT TIMEOUT MIRROR TARGET.bvh POSES.jsonl EXPECTED_BUNDLES
# (EXPECTED_BUNDLES '-': as many as POSES.jsonl has poses)
# Prints the figures; exit 0 if every bundle is within 1e-4 of the height.
use strict;
use warnings;
use IO::Socket::INET;
use IO::Select;
use JSON::PP;
use Protocol::OSC;

my ($port, $timeout, $mirror, $bvh, $jsonl, $expect) = @ARGV;
die "usage: vmc_decode.pl PORT TIMEOUT MIRROR TARGET.bvh POSES.jsonl N\n" unless defined $expect;

# Unity's humanoid tree: a bone's parent is the first of its candidates the
# avatar has
my %parent = (
  Hips => [], Spine => ['Hips'], Chest => ['Spine'], UpperChest => ['Chest'],
  Neck => ['UpperChest', 'Chest'], Head => ['Neck', 'UpperChest', 'Chest'],
  LeftEye => ['Head'], RightEye => ['Head'], Jaw => ['Head'],
);
for my $s ('Left', 'Right') {
  $parent{"${s}UpperLeg"} = ['Hips'];
  $parent{"${s}LowerLeg"} = ["${s}UpperLeg"];
  $parent{"${s}Foot"} = ["${s}LowerLeg"];
  $parent{"${s}Toes"} = ["${s}Foot"];
  $parent{"${s}Shoulder"} = ['UpperChest', 'Chest'];
  $parent{"${s}UpperArm"} = ["${s}Shoulder", 'UpperChest', 'Chest'];
  $parent{"${s}LowerArm"} = ["${s}UpperArm"];
  $parent{"${s}Hand"} = ["${s}LowerArm"];
  for my $f ('Thumb', 'Index', 'Middle', 'Ring', 'Little') {
    $parent{"${s}${f}Proximal"} = ["${s}Hand"];
    $parent{"${s}${f}Intermediate"} = ["${s}${f}Proximal"];
    $parent{"${s}${f}Distal"} = ["${s}${f}Intermediate"];
  }
}

# the target skeleton: joint names (VRM bone names), parents, offsets
my (@names, @par, @off, @stack);
my $pending;
open my $bf, '<', $bvh or die "$bvh: $!\n";
while (<$bf>) {
  last if /^MOTION/;
  if (/^\s*(?:ROOT|JOINT)\s+(\S+)/) {
    push @names, $1;
    push @par, @stack ? $stack[-1] : -1;
    $pending = $#names;
  } elsif (/^\s*End Site/) {
    $pending = -2;
  } elsif (/^\s*\{/) {
    push @stack, $pending;
  } elsif (/^\s*\}/) {
    pop @stack;
  } elsif (/^\s*OFFSET\s+(\S+)\s+(\S+)\s+(\S+)/ && @stack && $stack[-1] >= 0) {
    $off[$stack[-1]] = [$1, $2, $3];
  }
}
close $bf;
# Unity's name of a VRM bone: a capital, but for the thumbs
sub unity_name {
  my $v = shift;
  my %th = (leftThumbMetacarpal => 'LeftThumbProximal', leftThumbProximal => 'LeftThumbIntermediate',
            rightThumbMetacarpal => 'RightThumbProximal', rightThumbProximal => 'RightThumbIntermediate');
  return $th{$v} // ucfirst $v;
}
# the published poses list an avatar's joints in the VRM humanoid's bone
# order (VRM 1.0's table: rt_avatar.h), not TARGET.bvh's depth-first one
my @vrm = qw(hips spine chest upperChest neck head leftEye rightEye jaw
  leftUpperLeg leftLowerLeg leftFoot leftToes rightUpperLeg rightLowerLeg rightFoot rightToes
  leftShoulder leftUpperArm leftLowerArm leftHand rightShoulder rightUpperArm rightLowerArm rightHand);
for my $s ('left', 'right') {
  push @vrm, "${s}ThumbMetacarpal", "${s}ThumbProximal", "${s}ThumbDistal";
  push @vrm, map { ("$s${_}Proximal", "$s${_}Intermediate", "$s${_}Distal") } qw(Index Middle Ring Little);
}
my %rank;
$rank{$vrm[$_]} = $_ for 0 .. $#vrm;
my @by_rank = sort { $rank{$names[$a]} <=> $rank{$names[$b]} } grep { exists $rank{$names[$_]} } 0 .. $#names;
die "$bvh: joints that are not VRM humanoid bones\n" unless @by_rank == @names;
my %jidx; # Unity name -> the pose's joint index
my %bvhj; # Unity name -> TARGET.bvh joint
for my $k (0 .. $#by_rank) {
  $jidx{unity_name($names[$by_rank[$k]])} = $k;
  $bvhj{unity_name($names[$by_rank[$k]])} = $by_rank[$k];
}
sub to_unity { my @p = @_; if ($mirror eq 'x') { $p[0] = -$p[0] } else { $p[2] = -$p[2] } @p }
# rest world positions and the height
my @rest;
for my $j (0 .. $#names) {
  my @o = @{$off[$j]};
  $rest[$j] = $par[$j] >= 0 ? [map { $rest[$par[$j]][$_] + $o[$_] } 0 .. 2] : [@o];
}
my ($ymin, $ymax) = (1e9, -1e9);
for (@rest) { $ymin = $_->[1] if $_->[1] < $ymin; $ymax = $_->[1] if $_->[1] > $ymax }
my $height = $ymax - $ymin;

sub qmul {
  my ($a, $b) = @_; # x y z w
  return [$a->[3] * $b->[0] + $a->[0] * $b->[3] + $a->[1] * $b->[2] - $a->[2] * $b->[1],
          $a->[3] * $b->[1] - $a->[0] * $b->[2] + $a->[1] * $b->[3] + $a->[2] * $b->[0],
          $a->[3] * $b->[2] + $a->[0] * $b->[1] - $a->[1] * $b->[0] + $a->[2] * $b->[3],
          $a->[3] * $b->[3] - $a->[0] * $b->[0] - $a->[1] * $b->[1] - $a->[2] * $b->[2]];
}
sub qrot {
  my ($q, $v) = @_;
  my $r = qmul(qmul($q, [@$v, 0]), [-$q->[0], -$q->[1], -$q->[2], $q->[3]]);
  return [@$r[0 .. 2]];
}

my $sock = IO::Socket::INET->new(LocalAddr => '127.0.0.1', LocalPort => $port, Proto => 'udp',
                                 ReuseAddr => 1) or die "udp $port: $!\n";
print STDERR "ready\n";
my $osc = Protocol::OSC->new;
my $sel = IO::Select->new($sock);
my @bundles;
while ($sel->can_read($timeout)) {
  my $data;
  $sock->recv($data, 65536);
  my $p = eval { $osc->parse($data) };
  die "not an OSC bundle (" . length($data) . " bytes)\n" unless $p && ref $p eq 'Protocol::OSC::Bundle';
  my (%bone, $root);
  for my $m ($p->packets) {
    my ($path, $type, @a) = @$m;
    if ($path eq '/VMC/Ext/Bone/Pos' || $path eq '/VMC/Ext/Root/Pos') {
      die "$path: type tags $type, not sfffffff\n" unless $type eq 'sfffffff';
      my $e = {p => [@a[1 .. 3]], q => [@a[4 .. 7]]};
      if ($path eq '/VMC/Ext/Root/Pos') { $root = $e } else { $bone{$a[0]} = $e }
    }
  }
  die "a bundle without /VMC/Ext/Root/Pos\n" unless $root;
  push @bundles, [$root, \%bone];
}
open my $jf, '<', $jsonl or die "$jsonl: $!\n";
my @poses = map { decode_json($_) } grep { /\S/ } <$jf>;
close $jf;
$expect = @poses if $expect eq '-';
die "received " . scalar(@bundles) . " bundles, expected $expect\n" unless @bundles == $expect;
die "poses: " . scalar(@poses) . ", bundles: " . scalar(@bundles) . "\n" unless @poses == @bundles;

my ($worst, $worst_rest) = (0, 0);
for my $i (0 .. $#bundles) {
  my ($root, $bone) = @{$bundles[$i]};
  my $pos = $poses[$i]{positions};
  die "pose $i: " . scalar(@$pos) . " positions for " . scalar(@names) . " joints\n"
    unless @$pos == @names;
  die "bundle $i: " . scalar(keys %$bone) . " bones, the target has " . scalar(@names) . "\n"
    unless keys %$bone == @names;
  my (%wp, %wq);
  my @order = sort { $jidx{$a} <=> $jidx{$b} } keys %$bone; # parents first
  for my $b (@order) {
    die "bundle $i: bone $b is not a bone of the target\n" unless defined $jidx{$b};
    my ($pp, $pq) = ($root->{p}, $root->{q});
    if ($b ne 'Hips') {
      my ($pn) = grep { exists $bone->{$_} } @{$parent{$b}};
      die "bundle $i: $b has no parent bone\n" unless $pn;
      ($pp, $pq) = ($wp{$pn}, $wq{$pn});
      # the local position is the rest offset from the parent
      my $j = $bvhj{$b}, my $pj = $bvhj{$pn};
      my @ro = to_unity(map { $rest[$j][$_] - $rest[$pj][$_] } 0 .. 2);
      for (0 .. 2) { my $e = abs($ro[$_] - $bone->{$b}{p}[$_]); $worst_rest = $e if $e > $worst_rest }
    }
    my $r = qrot($pq, $bone->{$b}{p});
    $wp{$b} = [map { $pp->[$_] + $r->[$_] } 0 .. 2];
    $wq{$b} = qmul($pq, $bone->{$b}{q});
    my $j = $jidx{$b};
    my @want = to_unity(@{$pos->[$j]});
    for (0 .. 2) { my $e = abs($want[$_] - $wp{$b}[$_]); $worst = $e if $e > $worst }
    printf STDERR "%s want %s got %s\n", $b, join(" ", map { sprintf "%.3f", $_ } @want), join(" ", map { sprintf "%.3f", $_ } @{$wp{$b}}) if $ENV{VMC_DEBUG} && $i == 0;
  }
}
printf "bundles %d, height %.4f m, worst world joint %.3g m (%.3g of the height), worst rest offset %.3g m\n",
  scalar(@bundles), $height, $worst, $worst / $height, $worst_rest;
exit($worst <= 1e-4 * $height && $worst_rest <= 1e-6 ? 0 : 1);
