// Pinocchio's ABA and ABA derivatives behind a C ABI, so that the fused engine
// (cdm_arm/fast.py) can call them from compiled code instead of through Python.
//
// Nothing here computes dynamics: every call goes to Pinocchio's own compiled
// algorithms in libpinocchio_default (the library the Python bindings use), with
// the same template arguments (double, JointCollectionDefault, Eigen::Ref
// vectors) and the same convention (aba: WORLD, as cdm_arm's Python calls pass it), so
// the results are those of pinocchio.aba / pinocchio.computeABADerivatives.
//
// The model is rebuilt from the Python model's numbers (cdm_arm/native/__init__.py
// reads them): parents, joint kinds and axes, joint placements, link inertias,
// armature and gravity. cdm_arm checks the rebuilt model against the Python one
// before using it.
//
// All arguments are passed as intptr_t (addresses included), the simplest ABI
// for a call from numba.

#include <pinocchio/multibody.hpp>
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/aba-derivatives.hpp>

#include <cstdint>
#include <exception>
#include <stdexcept>
#include <string>

namespace {

using Model = pinocchio::Model;
using Data = pinocchio::Data;
using Vec = Eigen::VectorXd;
using ConstRef = Eigen::Ref<const Vec>;
using ConstMap = Eigen::Map<const Vec>;
using RowMajorMap = Eigen::Map<Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>;

// Joint kinds, as numbered by cdm_arm/native/__init__.py (JOINT_KINDS).
pinocchio::JointModel joint_of_kind(int kind, const double* axis) {
  const Eigen::Vector3d a(axis[0], axis[1], axis[2]);
  switch (kind) {
    case 0: return pinocchio::JointModelRX();
    case 1: return pinocchio::JointModelRY();
    case 2: return pinocchio::JointModelRZ();
    case 3: return pinocchio::JointModelRevoluteUnaligned(a);
    case 4: return pinocchio::JointModelPX();
    case 5: return pinocchio::JointModelPY();
    case 6: return pinocchio::JointModelPZ();
    case 7: return pinocchio::JointModelPrismaticUnaligned(a);
    default: throw std::invalid_argument("unknown joint kind");
  }
}

// The arguments of one call: the model, its data and the input vectors, mapped in place.
struct Call {
  const Model& model;
  Data& data;
  const ConstMap q, v, tau;
  Call(std::intptr_t m, std::intptr_t d, std::intptr_t q_, std::intptr_t v_, std::intptr_t t_)
      : model(*reinterpret_cast<const Model*>(m)),
        data(*reinterpret_cast<Data*>(d)),
        q(reinterpret_cast<const double*>(q_), model.nq),
        v(reinterpret_cast<const double*>(v_), model.nv),
        tau(reinterpret_cast<const double*>(t_), model.nv) {}
};

}  // namespace

extern "C" {

// Returns a Model* (as an integer), or 0 on failure.
//   parents[i], kinds[i]: joint i+1's parent joint index and kind (i < n_joints)
//   axes: 3 per joint; placements: 12 per joint (rotation row-major, then translation)
//   inertias: 10 per joint (mass, lever xyz, inertia about the COM: xx xy xz yy yz zz)
//   armature: nv values; gravity: 3 values (linear part)
std::intptr_t cdm_model_new(std::intptr_t n_joints, std::intptr_t parents_, std::intptr_t kinds_,
                            std::intptr_t axes_, std::intptr_t placements_,
                            std::intptr_t inertias_, std::intptr_t armature_,
                            std::intptr_t gravity_) {
  try {
    const auto* parents = reinterpret_cast<const std::int64_t*>(parents_);
    const auto* kinds = reinterpret_cast<const std::int64_t*>(kinds_);
    const auto* axes = reinterpret_cast<const double*>(axes_);
    const auto* placements = reinterpret_cast<const double*>(placements_);
    const auto* inertias = reinterpret_cast<const double*>(inertias_);
    const auto* armature = reinterpret_cast<const double*>(armature_);
    const auto* gravity = reinterpret_cast<const double*>(gravity_);
    auto* model = new Model();
    for (std::intptr_t i = 0; i < n_joints; ++i) {
      const double* p = placements + 12 * i;
      Eigen::Matrix3d R;
      R << p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8];
      const pinocchio::SE3 placement(R, Eigen::Vector3d(p[9], p[10], p[11]));
      const auto id = model->addJoint(static_cast<pinocchio::JointIndex>(parents[i]),
                                      joint_of_kind(static_cast<int>(kinds[i]), axes + 3 * i),
                                      placement, "joint_" + std::to_string(i + 1));
      const double* in = inertias + 10 * i;
      const pinocchio::Symmetric3 I(in[4], in[5], in[7], in[6], in[8], in[9]);
      model->inertias[id] = pinocchio::Inertia(in[0], Eigen::Vector3d(in[1], in[2], in[3]), I);
    }
    model->armature = ConstMap(armature, model->nv);
    model->gravity.linear(Eigen::Vector3d(gravity[0], gravity[1], gravity[2]));
    model->gravity.angular().setZero();
    return reinterpret_cast<std::intptr_t>(model);
  } catch (const std::exception&) {
    return 0;
  }
}

void cdm_model_free(std::intptr_t model) { delete reinterpret_cast<Model*>(model); }

std::intptr_t cdm_model_nv(std::intptr_t model) { return reinterpret_cast<Model*>(model)->nv; }

std::intptr_t cdm_data_new(std::intptr_t model) {
  return reinterpret_cast<std::intptr_t>(new Data(*reinterpret_cast<Model*>(model)));
}

void cdm_data_free(std::intptr_t data) { delete reinterpret_cast<Data*>(data); }

// ddq = ABA(q, v, tau)  (pinocchio.aba with Convention.WORLD: on short chains about a fifth
// faster than the LOCAL default, benchmarks/speed.py; equal to round-off).
void cdm_aba(std::intptr_t model, std::intptr_t data, std::intptr_t q, std::intptr_t v,
             std::intptr_t tau, std::intptr_t ddq) {
  const Call c(model, data, q, v, tau);
  pinocchio::aba(c.model, c.data, ConstRef(c.q), ConstRef(c.v), ConstRef(c.tau),
                 pinocchio::Convention::WORLD);
  Eigen::Map<Vec>(reinterpret_cast<double*>(ddq), c.model.nv) = c.data.ddq;
}

// out = [ddq (nv), ddq_dq (nv x nv), ddq_dv (nv x nv), Minv (nv x nv)], matrices row-major
// (pinocchio.computeABADerivatives; Minv filled symmetric as the Python binding returns it).
void cdm_aba_derivatives(std::intptr_t model, std::intptr_t data, std::intptr_t q,
                         std::intptr_t v, std::intptr_t tau, std::intptr_t out_) {
  const Call c(model, data, q, v, tau);
  pinocchio::computeABADerivatives(c.model, c.data, ConstRef(c.q), ConstRef(c.v),
                                   ConstRef(c.tau));
  Data& d = c.data;
  d.Minv.triangularView<Eigen::StrictlyLower>() =
      d.Minv.transpose().triangularView<Eigen::StrictlyLower>();
  const int nv = c.model.nv;
  double* out = reinterpret_cast<double*>(out_);
  Eigen::Map<Vec>(out, nv) = d.ddq;
  RowMajorMap(out + nv, nv, nv) = d.ddq_dq;
  RowMajorMap(out + nv + nv * nv, nv, nv) = d.ddq_dv;
  RowMajorMap(out + nv + 2 * nv * nv, nv, nv) = d.Minv;
}

// out as cdm_aba_derivatives, but only ddq and Minv written (ddq_dq, ddq_dv left as they
// are): pinocchio.aba (WORLD) then pinocchio.computeMinverse(model, data), which reuses that
// ABA's factorisation. The plant's Jacobian with the link derivatives of an earlier point.
void cdm_aba_minv(std::intptr_t model, std::intptr_t data, std::intptr_t q, std::intptr_t v,
                  std::intptr_t tau, std::intptr_t out_) {
  const Call c(model, data, q, v, tau);
  pinocchio::aba(c.model, c.data, ConstRef(c.q), ConstRef(c.v), ConstRef(c.tau),
                 pinocchio::Convention::WORLD);
  Data& d = c.data;
  pinocchio::computeMinverse(c.model, d);
  d.Minv.triangularView<Eigen::StrictlyLower>() =
      d.Minv.transpose().triangularView<Eigen::StrictlyLower>();
  const int nv = c.model.nv;
  double* out = reinterpret_cast<double*>(out_);
  Eigen::Map<Vec>(out, nv) = d.ddq;
  RowMajorMap(out + nv + 2 * nv * nv, nv, nv) = d.Minv;
}

}  // extern "C"
